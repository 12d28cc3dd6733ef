"""Motion priors (paper, "Motion Priors"): constant-velocity translation prior and the rotation prior as a
3-D Gaussian blur of each particle's distribution on the Euler grid.

Convention:
    Translations in metres (camera frame). Rotation distributions live on :class:`rbpf.rotations.EulerGrid`
    bins, flat index ``(i_a · n_e + i_e) · n_g + i_g``. Azimuth and in-plane angle are periodic; elevation
    runs over [-90°, 90°] and continues over each pole onto the sheet rolled by half a turn in azimuth and
    in-plane angle, by the identity ``(a, e, g) ≡ (a + π, π − e, g + π)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from rbpf.rotations import EulerGrid

__all__ = ["constant_velocity_prior", "gaussian_taps", "BlurOperators", "rotation_blur_operators",
           "rotation_prior_blur"]


def constant_velocity_prior(translations: Tensor, mean: Tensor, prev_mean: Tensor, alpha: float,
                            sigma: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Eq. (constant velocity): ``T_k ~ N(T_{k-1} + α (T_{k-1} − T_{k-2}), Σ_T)`` with diagonal ``Σ_T``.

    The velocity is that of the filter's mean translation (``mean − prev_mean``), shared by all particles.

    Args:
        translations: particle translations ``T_{k-1}^i`` (metres).
        mean, prev_mean: the mean translations at k-1 and k-2.
        alpha: velocity factor α.
        sigma: standard deviations of the noise per axis (metres); zeros give the exact mean.
        generator: source of the Gaussian noise (drawn on its device, then moved).

    Shape: translations (N, 3), mean (3,), prev_mean (3,), sigma (3,) → (N, 3)
    """
    if translations.ndim != 2 or translations.shape[1] != 3:
        raise ValueError(f"translations must be (N, 3), got {tuple(translations.shape)}")
    dev = generator.device if generator is not None else translations.device
    noise = torch.randn(translations.shape, generator=generator, dtype=translations.dtype, device=dev)
    return translations + alpha * (mean - prev_mean) + noise.to(translations.device) * sigma.to(translations)


def gaussian_taps(sigma_bins: float, truncate: float = 3.0) -> Tensor:
    """Normalised 1-D Gaussian taps at offsets ``-r..r`` bins, ``r = ceil(truncate · σ)`` (``[1.]`` for σ = 0).

    Shape: → (2r + 1,) float64
    """
    if sigma_bins < 0:
        raise ValueError(f"rotation blur sigma must be >= 0, got {sigma_bins}")
    if sigma_bins == 0:
        return torch.ones(1, dtype=torch.float64)
    r = int(math.ceil(truncate * sigma_bins))
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    w = torch.exp(-0.5 * (x / sigma_bins) ** 2)
    return w / w.sum()


def _circulant(n: int, taps: Tensor) -> Tensor:
    r = (taps.numel() - 1) // 2
    C = torch.zeros(n, n, dtype=torch.float64)
    rows = torch.arange(n)
    for k, w in enumerate(taps.tolist()):
        C[rows, (rows + k - r) % n] += w
    return C


def _elevation_fold(n_e: int, taps: Tensor) -> Tensor:
    """``[A | B]`` (n_e × 2 n_e): output row e reads row p = e + δ of the same sheet (A) or, beyond a pole,
    row ``reflect(p)`` of the half-turn-rolled sheet (B). A pole row is the same rotation on both sheets,
    so reading a pole takes half from each."""
    r = (taps.numel() - 1) // 2
    period = 2 * (n_e - 1)
    F = torch.zeros(n_e, 2 * n_e, dtype=torch.float64)
    for e in range(n_e):
        for k, w in enumerate(taps.tolist()):
            q = (e + k - r) % period
            if q in (0, n_e - 1):
                F[e, q] += 0.5 * w
                F[e, n_e + q] += 0.5 * w
            elif q < n_e:
                F[e, q] += w
            else:
                F[e, n_e + period - q] += w
    return F


@dataclass
class BlurOperators:
    """Banded 1-D blur matrices of :func:`rotation_prior_blur` for one grid (see :func:`rotation_blur_operators`).

    The elevation blur reads the sheet itself (``elevation``) and, for the few rows within the kernel radius of
    a pole (``pole_out_rows``), the half-turn-rolled sheet (its ``pole_rows``, weighted by ``elevation_rolled``).

    Shape: azimuth (n_a, n_a), elevation (n_e, n_e), elevation_rolled (Q, P), pole_rows (P,), pole_out_rows (Q,),
        inplane (n_g, n_g)
    """

    shape: tuple[int, int, int]
    azimuth: Tensor
    elevation: Tensor
    elevation_rolled: Tensor
    pole_rows: Tensor
    pole_out_rows: Tensor
    inplane: Tensor


def rotation_blur_operators(grid: EulerGrid, sigma_deg: float, truncate: float = 3.0, dtype=torch.float32,
                            device=None) -> BlurOperators:
    """Build the separable blur of the rotation prior ``N(R_{k-1}, Σ_R)``, ``Σ_R = diag(σ²)`` in Euler angles.

    Args:
        grid: the rotation grid.
        sigma_deg: standard deviation σ per Euler axis, degrees.
        truncate: taps out to ``truncate · σ``.
    """
    taps = gaussian_taps(float(sigma_deg) / grid.step_deg, truncate)
    n_a, n_e, n_g = grid.shape
    fold = _elevation_fold(n_e, taps)
    rolled = fold[:, n_e:]
    rows = torch.nonzero(rolled.abs().sum(0) > 0).flatten()  # rolled rows read …
    out_rows = torch.nonzero(rolled.abs().sum(1) > 0).flatten()  # … by these rows (both near the poles)
    mats = (_circulant(n_a, taps), fold[:, :n_e], rolled[out_rows][:, rows], _circulant(n_g, taps).T)
    a, e, e_rolled, g = (o.to(dtype=dtype, device=device).contiguous() for o in mats)
    return BlurOperators(grid.shape, a, e, e_rolled, rows.to(device), out_rows.to(device), g)


def rotation_prior_blur(distributions: Tensor, ops: BlurOperators, out: Tensor | None = None,
                        workspace: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Eq. (rotation prior): 3-D Gaussian blur of each distribution, as three 1-D products (matmuls with the
    small banded matrices of ``ops``: in-plane, elevation across the poles, then azimuth; they commute).

    Periodic in azimuth and in-plane angle; over a pole the elevation continues on the half-turn-rolled
    sheet. The operator keeps constants constant; each distribution's total mass is then restored exactly
    (bins within the kernel radius of a pole, where the Euler grid covers a rotation many times, would
    otherwise gain or lose a little).

    Args:
        distributions: non-negative distributions (any scale).
        ops: from :func:`rotation_blur_operators`.
        out: optional result buffer (same shape, contiguous).
        workspace: optional buffers ``(U·M,)`` and ``(U·M,)`` (or larger) of the same dtype, reused across calls.

    Shape: distributions (U, M) → (U, M), M = n_a · n_e · n_g
    """
    n_a, n_e, n_g = ops.shape
    U, M = distributions.shape
    if M != n_a * n_e * n_g:
        raise ValueError(f"distributions have {M} bins, the blur is for a {ops.shape} grid")
    if workspace is None:
        workspace = (distributions.new_empty(U * M), distributions.new_empty(U * M))
    y = workspace[0][: U * M]
    torch.mm(distributions.view(-1, n_g), ops.inplane, out=y.view(U * n_a * n_e, n_g))
    src = y.view(U * n_a, n_e, n_g)
    blurred = workspace[1][: U * M].view(U * n_a, n_e, n_g)
    torch.matmul(ops.elevation, src, out=blurred)
    if ops.pole_rows.numel():  # over a pole the elevation continues on the half-turn-rolled sheet
        band = src.view(U, n_a, n_e, n_g).index_select(2, ops.pole_rows)
        band = torch.roll(band, shifts=(n_a // 2, n_g // 2), dims=(1, 3))
        blurred.index_add_(1, ops.pole_out_rows, torch.matmul(ops.elevation_rolled, band.reshape(U * n_a, -1, n_g)))
    if out is None:
        out = torch.empty_like(distributions)
    torch.matmul(ops.azimuth, blurred.view(U, n_a, n_e * n_g), out=out.view(U, n_a, n_e * n_g))
    mass_in = distributions.sum(1, keepdim=True)
    mass_out = out.sum(1, keepdim=True)
    out.mul_(mass_in / mass_out.clamp_min(torch.finfo(out.dtype).tiny))
    return out
