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
    ``radius`` is the kernel radius r in bins (taps at offsets ``-r..r``).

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
    radius: int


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
    return BlurOperators(grid.shape, a, e, e_rolled, rows.to(device), out_rows.to(device), g,
                         (taps.numel() - 1) // 2)


def rotation_prior_blur(distributions: Tensor, ops: BlurOperators, out: Tensor | None = None,
                        workspace: Tensor | None = None) -> Tensor:
    """Eq. (rotation prior): 3-D Gaussian blur of each distribution, as three 1-D products (matmuls with the
    small banded matrices of ``ops``: in-plane, elevation across the poles, then azimuth; they commute).

    Periodic in azimuth and in-plane angle; over a pole the elevation continues on the half-turn-rolled
    sheet. The operator keeps constants constant; each distribution's total mass is then restored exactly
    (bins within the kernel radius of a pole, where the Euler grid covers a rotation many times, would
    otherwise gain or lose a little).

    Distributions that are exactly zero outside a narrow azimuth range (at most half a turn with the kernel
    radius on both sides; typical after a few frames, when far bins have underflowed to 0) are blurred only
    within a box around their support (:func:`_windowed_blur`, ``_WINDOW_ROWS`` at a time, unless a batch's box
    exceeds ``_MAX_BOX`` of the grid); the others take the dense products. Both give the same result up to
    float rounding, exact zeros where no mass reaches, and all-zero distributions stay zero. Finding the
    support synchronises a device.

    Args:
        distributions: non-negative distributions (any scale).
        ops: from :func:`rotation_blur_operators`.
        out: optional result buffer (same shape, contiguous; not ``distributions`` itself).
        workspace: optional buffer of ``U·M`` (or more) elements of the same dtype, reused across calls (the
            dense products need one intermediate besides ``out``).

    Shape: distributions (U, M) → (U, M), M = n_a · n_e · n_g
    """
    n_a, n_e, n_g = ops.shape
    U, M = distributions.shape
    if M != n_a * n_e * n_g:
        raise ValueError(f"distributions have {M} bins, the blur is for a {ops.shape} grid")
    if out is None:
        out = torch.empty_like(distributions)
    elif U and out.data_ptr() == distributions.data_ptr():
        raise ValueError("rotation_prior_blur: out must be another buffer than the distributions (not in place)")
    if U == 0:
        return out
    x = distributions.contiguous()
    slabs = x.view(U, n_a, n_e * n_g)  # one (elevation × in-plane) slab per azimuth
    r = ops.radius
    # a few bins of each slab first: when these alone already span too many azimuths, go dense at once
    if not _fits(slabs[:, :, ::_PROBE_STRIDE].amax(2) > 0, r).any():
        return _dense_blur(x, ops, out, workspace)
    # the sum of each slab (a product with ones: at memory speed) is > 0 exactly where a bin is (bins ≥ 0)
    slab_mass = torch.mv(x.view(U * n_a, -1), x.new_ones(n_e * n_g)).view(U, n_a)
    mass_in = slab_mass.sum(1)
    a_held = (slab_mass > 0).cpu()
    nonzero = a_held.any(1)
    windowed = nonzero & _fits(a_held, r)
    boxed = torch.zeros_like(windowed)  # the rows the windowed blur took, _WINDOW_ROWS at a time (bounded memory)
    for rows in torch.nonzero(windowed).flatten().split(_WINDOW_ROWS):
        if rows.numel() and _windowed_blur(x, ops, out, rows, a_held[rows], mass_in[rows.to(x.device)]):
            boxed[rows] = True
    dense = nonzero & ~boxed
    if dense.all():
        return _dense_blur(x, ops, out, workspace, mass_in)
    if not nonzero.all():  # all-zero distributions stay zero
        out.index_fill_(0, torch.nonzero(~nonzero).flatten().to(x.device), 0.0)
    if dense.any():
        rows = torch.nonzero(dense).flatten().to(x.device)
        dense_part = _dense_blur(x.index_select(0, rows), ops, workspace=workspace, mass_in=mass_in[rows])
        out.index_copy_(0, rows, dense_part)
    return out


#: the stride of the first look at each azimuth slab (a prime: the few bins read spread over the slab)
_PROBE_STRIDE = 331
#: the largest box, as a share of the grid, that the windowed blur takes on (beyond, the dense products are faster)
_MAX_BOX = 1 / 3
#: distributions per windowed blur: its temporaries (a few boxes of up to ``_MAX_BOX`` of the grid per row) stay
#: a few MB instead of growing with the particle count; each batch gets its own, tighter, shared windows
_WINDOW_ROWS = 32
#: floats of the pole band the dense blur copies at a time (16 MB in float32)
_POLE_CHUNK = 1 << 22


def _periodic_support(mask: Tensor) -> tuple[Tensor, Tensor]:
    """The shortest circular range of each row covering its True entries: first index and length (0 and 0
    for an empty row). Deterministic (the first of equally long gaps is cut).

    Shape: mask (U, n) bool → (U,), (U,) int64
    """
    U, n = mask.shape
    pos = torch.arange(2 * n)
    # the next True at or after each position of the doubled row
    nxt = torch.where(torch.cat((mask, mask), 1), pos, 2 * n).flip(1).cummin(1).values.flip(1)
    gap = torch.where(mask, nxt[:, 1:n + 1] - pos[:n] - 1, -1)  # run of False after each True
    longest, after = gap.max(1)
    empty = ~mask.any(1)
    start = torch.where(empty, 0, (after + longest + 1) % n)
    return start, torch.where(empty, 0, n - longest)


def _fits(held: Tensor, r: int) -> Tensor:
    """Whether each row's circular support, dilated by ``r`` on both sides, spans at most half the circle.

    Shape: held (U, n) bool → (U,) bool (CPU)
    """
    _, width = _periodic_support(held.cpu())
    return width + 2 * r <= held.shape[1] // 2


def _periodic_window(held: Tensor, r: int) -> Tensor:
    """Indices of a window of common length (at most n) per row covering its True entries dilated by ``r``,
    wrapping around. Shape: held (B, n) bool, no row empty → (B, L) int64"""
    n = held.shape[1]
    start, width = _periodic_support(held)
    return (start[:, None] - r + torch.arange(min(n, int(width.max()) + 2 * r))) % n


def _segments(window: Tensor) -> list[tuple[slice, slice]]:
    """A circular window (consecutive indices mod n, as from :func:`_periodic_window`) as at most two plain
    ranges: pairs (range on the axis, range in the window)."""
    start, L = int(window[0]), window.numel()
    first = min(L, int(window.max()) + 1 - start)
    pieces = [(slice(start, start + first), slice(0, first))]
    return pieces + ([(slice(0, L - first), slice(first, L))] if first < L else [])


def _windowed_blur(x: Tensor, ops: BlurOperators, out: Tensor, rows: Tensor, a_held: Tensor, mass_in: Tensor
                   ) -> bool:
    """The blur of distributions ``rows`` computed only over a box that contains each one's support dilated by
    the kernel radius r — its own azimuth window, and elevation and in-plane windows shared by the batch —
    written into ``out`` (zeros outside the box). Returns False, leaving ``out`` untouched, when the box exceeds
    ``_MAX_BOX`` of the grid.

    Outside the box the result is exactly zero, and only bins of the box hold mass, so the 1-D operators
    restricted to the window indices (``op[w][:, w]``, wrap-around included) give the dense result; as the
    windows are shared, or consecutive indices (mod n) of a circulant, so are these restrictions. Rows within r
    of a pole also reach the half-turn-rolled sheet: that share goes to the box shifted by half a turn in azimuth
    and in-plane angle, disjoint from the box as its azimuth window spans at most half a turn.

    Args:
        x: all distributions (contiguous).
        out: the result buffer of all distributions.
        rows: the distributions to blur, none all-zero, each with azimuth support + 2r at most half a turn.
        a_held: which of their azimuths hold mass.
        mass_in: their total masses.

    Shape: x (U, M), out (U, M), rows (B,) int64, a_held (B, n_a) bool (CPU), mass_in (B,)
    """
    n_a, n_e, n_g = ops.shape
    r, dev, B = ops.radius, x.device, rows.numel()
    a, rows = _periodic_window(a_held, r).to(dev), rows.to(dev)  # a: (B, L_a), per distribution
    slabs = (rows[:, None] * n_a + a).flatten()  # (B·L_a,): one (n_e, n_g) slab per azimuth
    box = x.view(-1, n_e * n_g).index_select(0, slabs).view(B * a.shape[1], n_e, n_g)
    line_mass = box.view(B, -1, n_e, n_g).sum(1)  # (B, n_e, n_g)
    g = _periodic_window((line_mass.sum((0, 1)) > 0).cpu()[None], r)[0]  # (L_g,), shared
    e_rows = torch.nonzero(line_mass.sum((0, 2)) > 0).flatten().cpu()
    e = slice(max(int(e_rows[0]) - r, 0), min(int(e_rows[-1]) + r, n_e - 1) + 1)  # shared
    L_a, L_e, L_g = a.shape[1], e.stop - e.start, g.numel()
    if L_a * L_e * L_g > _MAX_BOX * n_a * n_e * n_g:
        return False
    # the in-plane product onto the window's columns (it reads whole lines: bins outside the window are 0)
    y = torch.bmm(box[:, e], ops.inplane[:, g.to(dev)].expand(B * L_a, n_g, L_g)).view(B, L_a, L_e * L_g)
    # a circulant restricted to any L_a consecutive indices is its leading L_a × L_a block
    y = torch.matmul(ops.azimuth[:L_a, :L_a], y).view(B * L_a, L_e, L_g)
    shares = [(slabs, e, g, torch.matmul(ops.elevation[e, e], y))]  # (slabs, elevations, in-plane window, values)
    rolled = torch.zeros_like(ops.elevation)
    rolled[ops.pole_out_rows[:, None], ops.pole_rows] = ops.elevation_rolled
    into = torch.nonzero(rolled[e, e].abs().sum(1)).flatten().cpu()  # window rows the rolled sheet reaches
    if into.numel():  # the rolled share, from this box into the one half a turn away in azimuth and in-plane
        q = slice(int(into[0]), int(into[-1]) + 1)
        half_turn = (rows[:, None] * n_a + (a + n_a // 2) % n_a).flatten()
        shares.append((half_turn, slice(e.start + q.start, e.start + q.stop), (g + n_g // 2) % n_g,
                       torch.matmul(rolled[e, e][q], y)))
    mass_out = sum(v.view(B, -1).sum(1) for *_, v in shares)
    scale = (mass_in / mass_out.clamp_min(torch.finfo(y.dtype).tiny)).repeat_interleave(L_a)[:, None, None]
    if B == out.shape[0]:
        out.zero_()
    else:
        out.index_fill_(0, rows, 0.0)
    for where, e_range, g_window, v in shares:
        v.mul_(scale)
        for g_range, part in _segments(g_window):
            out.view(-1, n_e, n_g)[:, e_range, g_range].index_copy_(0, where, v[:, :, part])
    return True


def _dense_blur(distributions: Tensor, ops: BlurOperators, out: Tensor | None = None,
                workspace: Tensor | None = None, mass_in: Tensor | None = None) -> Tensor:
    """:func:`rotation_prior_blur` over every bin (three dense products with the banded matrices); ``mass_in``:
    the distributions' total masses, if already known. The in-plane product goes to ``out``, the elevation
    product to ``workspace``, and the azimuth product back to ``out``: one intermediate of U·M floats.

    Shape: distributions (U, M), mass_in (U,) → (U, M)
    """
    n_a, n_e, n_g = ops.shape
    U, M = distributions.shape
    if out is None:
        out = torch.empty_like(distributions)
    if mass_in is None:
        mass_in = distributions.sum(1)
    y = out.view(-1)
    torch.mm(distributions.view(-1, n_g), ops.inplane, out=y.view(U * n_a * n_e, n_g))
    src = y.view(U * n_a, n_e, n_g)
    blurred = (distributions.new_empty(U * M) if workspace is None else workspace[: U * M]).view(U * n_a, n_e, n_g)
    torch.matmul(ops.elevation, src, out=blurred)
    if ops.pole_rows.numel():  # over a pole the elevation continues on the half-turn-rolled sheet
        # a few distributions at a time: the band and its copies stay ~_POLE_CHUNK floats, not U·M·(2r+1)/n_e
        step = max(1, _POLE_CHUNK // (n_a * ops.pole_rows.numel() * n_g))
        src4, blurred4 = src.view(U, n_a, n_e, n_g), blurred.view(U, n_a, n_e, n_g)
        for i in range(0, U, step):
            band = torch.roll(src4[i:i + step].index_select(2, ops.pole_rows), shifts=(n_a // 2, n_g // 2), dims=(1, 3))
            blurred4[i:i + step].view(-1, n_e, n_g).index_add_(
                1, ops.pole_out_rows, torch.matmul(ops.elevation_rolled, band.view(-1, band.shape[2], n_g)))
    torch.matmul(ops.azimuth, blurred.view(U, n_a, n_e * n_g), out=out.view(U, n_a, n_e * n_g))
    mass_out = out.sum(1, keepdim=True)
    out.mul_(mass_in[:, None] / mass_out.clamp_min(torch.finfo(out.dtype).tiny))
    return out
