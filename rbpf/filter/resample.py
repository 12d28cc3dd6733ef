"""Resampling of particle sets: systematic (the paper's choice, Douc et al. 2005) and stratified.

Convention:
    Pure functions: weights in, ancestor indices out; all randomness comes from the given
    ``torch.Generator`` (drawn on its own device, returned on the weights' device).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["systematic_resample", "stratified_resample", "effective_sample_size"]


def _check(weights: Tensor) -> Tensor:
    if weights.ndim != 1 or weights.numel() == 0:
        raise ValueError(f"resampling weights must be a non-empty 1-D tensor, got shape {tuple(weights.shape)}")
    w = weights.double()
    total = w.sum()
    if not torch.isfinite(total) or total <= 0 or (w < 0).any():
        raise ValueError("resampling weights must be finite, non-negative and not all zero")
    return w / total


def _select(weights: Tensor, positions: Tensor) -> Tensor:
    cdf = torch.cumsum(weights, 0)
    cdf[-1] = 1.0
    idx = torch.searchsorted(cdf, positions.to(cdf), right=True)
    return idx.clamp_(max=weights.numel() - 1)


def systematic_resample(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Systematic resampling: one uniform offset ``u ~ U[0, 1/N)`` and positions ``u + i/N``.

    Every particle is copied ``floor(N w_i)`` or ``ceil(N w_i)`` times, in index order.

    Args:
        weights: non-negative importance weights (normalised here).
        generator: source of the single uniform draw.

    Returns:
        ancestor index of each new particle, non-decreasing.

    Shape: weights (N,) → (N,) int64
    """
    w = _check(weights)
    n = w.numel()
    u = torch.rand((), generator=generator, dtype=torch.float64, device=generator.device if generator else None)
    positions = (torch.arange(n, dtype=torch.float64, device=w.device) + u.to(w.device)) / n
    return _select(w, positions)


def stratified_resample(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Stratified resampling: one uniform draw in each stratum ``[i/N, (i+1)/N)``.

    Shape: weights (N,) → (N,) int64
    """
    w = _check(weights)
    n = w.numel()
    u = torch.rand(n, generator=generator, dtype=torch.float64, device=generator.device if generator else None)
    positions = (torch.arange(n, dtype=torch.float64, device=w.device) + u.to(w.device)) / n
    return _select(w, positions)


def effective_sample_size(weights: Tensor) -> Tensor:
    """``ESS = 1 / Σ w_i²`` of the normalised weights (N for uniform weights, 1 for a single survivor).

    Shape: weights (N,) → ()
    """
    w = _check(weights)
    return (1.0 / (w * w).sum()).to(weights.dtype)
