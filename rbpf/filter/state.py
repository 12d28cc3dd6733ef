"""Particle set of the Rao-Blackwellized filter: translations, one rotation distribution per particle,
weights, and the mean translations of the two previous frames (for the constant-velocity prior).

Convention:
    Particle i's rotation distribution is row ``index[i]`` of ``distributions`` (normalised, sum 1): after
    resampling, copies of one ancestor share a row, so each distinct distribution is stored — and blurred —
    once. Rows are over allocentric bins of the codebook's :class:`rbpf.rotations.EulerGrid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["ParticleState"]


@dataclass
class ParticleState:
    """State of N particles over M rotation bins; the big ``(·, M)`` buffers are allocated once and reused.

    Args:
        translations: particle translations (metres, camera frame).
        weights: normalised importance weights.
        distributions: buffer of distinct normalised rotation distributions; rows ``[:num_unique]`` are live.
        index: row of ``distributions`` that each particle carries.
        num_unique: live rows U.
        mean, prev_mean: mean translations at k-1 and k-2.

    Shape: translations (N, 3), weights (N,), distributions (N + 1, M), index (N,) int64, mean (3,)
    """

    translations: Tensor
    weights: Tensor
    distributions: Tensor
    index: Tensor
    num_unique: int
    mean: Tensor
    prev_mean: Tensor

    @property
    def num_particles(self) -> int:
        return self.translations.shape[0]

    @property
    def unique(self) -> Tensor:
        """The live distinct distributions. Shape: → (U, M)"""
        return self.distributions[: self.num_unique]

    def particle_distributions(self) -> Tensor:
        """Materialise every particle's distribution (for inspection; copies N × M). Shape: → (N, M)"""
        return self.unique[self.index]
