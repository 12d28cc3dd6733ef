"""Pose expectation (paper, "6D Object Pose Tracking Framework"): mean translation, rotation summary (max over
particles per bin), neighbourhood of the previous estimate, Markley average; entropy for diagnostics.

Convention:
    Distributions are over allocentric grid rotations (as the codebook is rendered, object on the optical
    axis). The estimate converts them to egocentric (object-to-camera) rotations with the viewing ray of the
    mean translation: ``R_ego = ray_rotation(t) · R_allo`` (:func:`rbpf.rotations.allocentric_to_egocentric`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from rbpf.rotations import markley_average, matrix_to_quaternion, quaternion_to_matrix, ray_rotation

__all__ = ["Estimate", "mean_translation", "rotation_summary", "summary_entropy", "rotation_estimate"]

#: The estimate leaves the previous estimate's neighbourhood for the global mode when the neighbourhood's
#: best bin holds less than this share of the mode's mass (a mode of a symmetry stays put; a wrong start or
#: a lost track does not lock the estimate, whose likelihood floor keeps every bin above 0).
REFOCUS_RATIO = 0.5


@dataclass
class Estimate:
    """One frame's pose estimate with its diagnostics.

    Args:
        R: egocentric object-to-camera rotation.
        t: translation (metres, camera frame).
        lost: tracking failure flagged (max similarity below the threshold).
        diagnostics: ``ess``, ``max_similarity``, ``entropy`` (nats, of the rotation summary), ``unique``
            (distinct distributions), ``initialized`` (this frame (re-)initialised the filter), ``timings``
            (seconds per stage).

    Shape: R (3, 3), t (3,)
    """

    R: Tensor
    t: Tensor
    lost: bool
    diagnostics: dict = field(default_factory=dict)

    @property
    def T(self) -> Tensor:
        """4×4 ``T_cam_obj`` (float64)."""
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3] = self.R.detach().double().cpu()
        T[:3, 3] = self.t.detach().double().cpu()
        return T


def mean_translation(translations: Tensor, weights: Tensor) -> Tensor:
    """Weighted mean of the particle translations (uni-modal in tracking).

    Shape: translations (N, 3), weights (N,) → (3,)
    """
    w = weights / weights.sum()
    return (w[:, None] * translations).sum(0)


def rotation_summary(distributions: Tensor, weights: Tensor | None = None) -> Tensor:
    """``P(R^E)``: the maximum over the particles' (normalised) distributions, bin by bin; with ``weights``,
    over the distributions scaled by them (particles that were not resampled keep unequal weights, and one of
    weight ≈ 0 must not set the rotation). Equal weights give the unweighted maximum times their value.

    Args:
        distributions: the distinct rotation distributions.
        weights: each row's weight relative to equal ones (N · w; the largest of the particles sharing it).

    Shape: distributions (U, M), weights (U,) → (M,)
    """
    if weights is None:
        return distributions.amax(dim=0)
    return (distributions * weights.to(distributions.dtype)[:, None]).amax(dim=0)


def summary_entropy(summary: Tensor) -> Tensor:
    """Entropy (nats) of the normalised summary distribution; ``log M`` when uniform.

    Shape: summary (M,) → ()
    """
    p = summary.float() / summary.float().sum()
    return torch.special.entr(p).sum(dtype=torch.float64)


def rotation_estimate(summary: Tensor, quaternions: Tensor, t: Tensor, previous: Tensor | None,
                      neighbourhood: float) -> Tensor:
    """Rotation expectation: the Markley average of the (egocentric) grid rotations within ``neighbourhood``
    of the previous estimate, weighted by the summary; around the summary's argmax on the first frame (or
    when the neighbourhood's best bin is below ``REFOCUS_RATIO`` of the argmax's).

    Args:
        summary: summary distribution over allocentric bins.
        quaternions: unit quaternions (w, x, y, z) of the allocentric grid bins.
        t: mean translation (its viewing ray converts allocentric ↔ egocentric).
        previous: previous egocentric estimate ``(3, 3)`` or None.
        neighbourhood: radius (radians, geodesic).

    Returns:
        egocentric rotation.

    Shape: summary (M,), quaternions (M, 4), t (3,), previous (3, 3) → (3, 3)
    """
    ray = ray_rotation(t.double())
    half_cos = math.cos(0.5 * neighbourhood)
    mask = None
    if previous is not None:
        ref = matrix_to_quaternion(ray.T @ previous.double()).to(quaternions)
        mask = (quaternions @ ref).abs() >= half_cos
        if not mask.any() or not bool(summary[mask].max() >= REFOCUS_RATIO * summary.max()):  # mode moved away
            mask = None
    if mask is None:
        ref = quaternions[summary.argmax()]
        mask = (quaternions @ ref).abs() >= half_cos
    q = markley_average(quaternions[mask].double(), summary[mask].double(), reference=ref.double())
    return (ray @ quaternion_to_matrix(q)).to(t.dtype)
