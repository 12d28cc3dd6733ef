"""Pose-error metrics: ADD, ADD-S, rotation / translation errors, the YCB-Video AUC, VSD (SIXD-17 and
BOP-19 forms), the T-LESS VSD recall and the rotation-coverage-percentile analysis of the paper.

Convention:
    Metres; object-to-camera poses ``(R, t)`` mapping model points ``x`` to camera points ``R x + t``
    (OpenCV camera frame); angles in radians. Depth images are float metres with 0 where there is no
    object / no measurement; pixel centres at integer coordinates (see :mod:`rbpf.camera`).
    Inputs may be numpy arrays or torch tensors; every function returns numpy values (evaluation side).
    Symmetric objects are scored with ADD-S (and VSD, which is symmetry-invariant by construction); the
    metrics themselves never need the object's symmetry note.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from rbpf.rotations import geodesic_angle, quaternion_angle

__all__ = [
    "VSD_CORRECT",
    "VSD_MIN_VISIB",
    "transform_points",
    "add",
    "adds",
    "rotation_error",
    "rotation_error_sym",
    "symmetry_rotations",
    "translation_error",
    "auc_ycbv",
    "accuracy_below",
    "depth_to_distance",
    "visibility_mask",
    "visibility_mask_est",
    "vsd_sixd17",
    "vsd_bop19",
    "BOP19_VSD_TAUS",
    "tless_vsd_recall",
    "rotation_coverage",
    "gaussian_baseline_distribution",
]

#: Misalignment tolerances of the BOP-19 VSD, relative to the object diameter (0.05, 0.10, ..., 0.50).
BOP19_VSD_TAUS = tuple(round(0.05 * k, 2) for k in range(1, 11))


def _np(x, name: str) -> np.ndarray:
    """float64 numpy view of an array-like or (any-device) tensor."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}") from err


def _check_poses(R: np.ndarray, t: np.ndarray, name: str) -> None:
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R_{name} must have shape (..., 3, 3), got {R.shape}")
    if t.shape != R.shape[:-2] + (3,):
        raise ValueError(f"t_{name} must have shape {R.shape[:-2] + (3,)} to match R_{name}, got {t.shape}")


def _pose_pair(R_est, t_est, R_gt, t_gt) -> tuple[np.ndarray, ...]:
    """float64 copies of an estimated and a ground-truth pose, with their shapes checked."""
    R_est, t_est, R_gt, t_gt = _np(R_est, "R_est"), _np(t_est, "t_est"), _np(R_gt, "R_gt"), _np(t_gt, "t_gt")
    _check_poses(R_est, t_est, "est")
    _check_poses(R_gt, t_gt, "gt")
    return R_est, t_est, R_gt, t_gt


def _check_points(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {points.shape}")


def _scalar_or_array(x: np.ndarray):
    return float(x) if x.ndim == 0 else x


def transform_points(points, R, t) -> np.ndarray:
    """Apply poses to model points: ``R x + t``.

    Shape: points (N, 3), R (..., 3, 3), t (..., 3) → (..., N, 3)
    """
    points, R, t = _np(points, "points"), _np(R, "R"), _np(t, "t")
    _check_points(points)
    if R.ndim < 2 or R.shape[-2:] != (3, 3) or t.shape != R.shape[:-2] + (3,):
        raise ValueError(f"R and t must have shapes (..., 3, 3) and (..., 3), got {R.shape} and {t.shape}")
    return points @ np.swapaxes(R, -1, -2) + t[..., None, :]


def add(points, R_est, t_est, R_gt, t_gt):
    """ADD (Hinterstoisser et al. 2012): mean distance between corresponding model points under the two poses.

    Returns:
        metres; a float for a single pose pair, else an array over the batch dimensions.

    Shape: points (N, 3), R_* (..., 3, 3), t_* (..., 3) → (...)
    """
    R_est, t_est, R_gt, t_gt = _pose_pair(R_est, t_est, R_gt, t_gt)
    diff = transform_points(points, R_est, t_est) - transform_points(points, R_gt, t_gt)
    return _scalar_or_array(np.linalg.norm(diff, axis=-1).mean(axis=-1))


def adds(points, R_est, t_est, R_gt, t_gt):
    """ADD-S / ADI: mean over the ground-truth-posed points of the distance to the nearest estimate-posed point.

    The metric for symmetric objects: a pose that differs from the ground truth by a symmetry of the point
    set scores 0. Nearest neighbours via a k-d tree per pose pair.

    Returns:
        metres; a float for a single pose pair, else an array over the batch dimensions.

    Shape: points (N, 3), R_* (..., 3, 3), t_* (..., 3) → (...)
    """
    R_est, t_est, R_gt, t_gt = _pose_pair(R_est, t_est, R_gt, t_gt)
    batch = np.broadcast_shapes(R_est.shape[:-2], R_gt.shape[:-2])
    p_est = transform_points(points, R_est, t_est)
    p_gt = transform_points(points, R_gt, t_gt)
    shape = batch + p_est.shape[-2:]
    flat_est = np.broadcast_to(p_est, shape).reshape(-1, *shape[-2:])
    flat_gt = np.broadcast_to(p_gt, shape).reshape(-1, *shape[-2:])
    out = np.array([cKDTree(e).query(g, k=1)[0].mean() for e, g in zip(flat_est, flat_gt)])
    return _scalar_or_array(out.reshape(batch))


def rotation_error(R_est, R_gt):
    """Geodesic angle of ``R_estᵀ R_gt`` in radians, in [0, π].

    Shape: R_est, R_gt broadcastable (..., 3, 3) → (...)
    """
    R_est, R_gt = _np(R_est, "R_est"), _np(R_gt, "R_gt")
    for name, R in (("R_est", R_est), ("R_gt", R_gt)):
        if R.ndim < 2 or R.shape[-2:] != (3, 3):
            raise ValueError(f"{name} must have shape (..., 3, 3), got {R.shape}")
    return _scalar_or_array(geodesic_angle(torch.from_numpy(R_est), torch.from_numpy(R_gt)).numpy())


def symmetry_rotations(symmetry) -> torch.Tensor | None:
    """Rotation parts of an object's discrete symmetry transforms (identity first), or None without one.

    Shape: → (K, 3, 3) float64
    """
    if symmetry is None or getattr(symmetry, "kind", "none") != "discrete":
        return None
    return torch.as_tensor(np.asarray(symmetry.transforms)[:, :3, :3], dtype=torch.float64)


def rotation_error_sym(R_est, R_gt, symmetry=None):
    """Geodesic error in radians, minimised over the object's symmetries (:class:`rbpf.objects.Symmetry` or
    None): discrete → ``min_k ∠(R_est, R_gt S_k)``; continuous about axis ``a`` → the angle between ``R_est a`` and
    ``R_gt S_k a``, least over the symmetry's discrete transforms ``S_k`` too (identity alone, or e.g. a half-turn
    across the axis that maps ``a`` to ``−a``, as BOP declares for objects with both kinds; a rotation about
    ``a`` is free); none → :func:`rotation_error`.

    Shape: R_est, R_gt (N, 3, 3) or (3, 3) → (N,) or scalar
    """
    single = np.ndim(R_est) == 2
    R_est = torch.as_tensor(_np(R_est, "R_est"), dtype=torch.float64).reshape(-1, 3, 3)
    R_gt = torch.as_tensor(_np(R_gt, "R_gt"), dtype=torch.float64).reshape(-1, 3, 3)
    kind = getattr(symmetry, "kind", "none") if symmetry is not None else "none"
    if kind == "continuous":
        a = torch.as_tensor(symmetry.axis, dtype=torch.float64)
        S = torch.as_tensor(np.asarray(symmetry.transforms)[:, :3, :3], dtype=torch.float64)  # (K, 3, 3)
        gt_axes = (R_gt[:, None] @ S[None]) @ a  # (N, K, 3): where each equivalent pose puts the axis
        err = torch.arccos(((R_est @ a)[:, None] * gt_axes).sum(-1).clamp(-1.0, 1.0)).amin(dim=1)
    elif (S := symmetry_rotations(symmetry)) is None:
        err = geodesic_angle(R_est, R_gt)
    else:
        err = geodesic_angle(R_est[:, None], R_gt[:, None] @ S[None]).amin(dim=1)
    return float(err[0]) if single else err.numpy()


def translation_error(t_est, t_gt):
    """Euclidean distance between translations, metres.

    Shape: t_est, t_gt broadcastable (..., 3) → (...)
    """
    t_est, t_gt = _np(t_est, "t_est"), _np(t_gt, "t_gt")
    if t_est.shape[-1:] != (3,) or t_gt.shape[-1:] != (3,):
        raise ValueError(f"t_est and t_gt must have shape (..., 3), got {t_est.shape} and {t_gt.shape}")
    return _scalar_or_array(np.linalg.norm(t_est - t_gt, axis=-1))


def _distances_1d(distances) -> np.ndarray:
    d = _np(distances, "distances").reshape(-1)
    if np.any(d[np.isfinite(d)] < 0):
        raise ValueError("distances must be >= 0 (inf / nan mark failures)")
    return d


def auc_ycbv(distances, max_threshold: float = 0.1) -> float:
    """Area under the accuracy–threshold curve, exactly as ``VOCap`` of the YCB-Video toolbox (PoseCNN).

    Toolbox procedure: distances above ``max_threshold`` (and inf / nan) are failures (set to inf); sort the
    n distances ``d₁ ≤ … ≤ d_n`` and pair them with accuracies ``aᵢ = i / n``; drop the failures (they still
    count in n); ``mrec = [0, d₁…d_k, max_threshold]``, ``mpre = [0, a₁…a_k, a_k]`` made non-decreasing by a
    running maximum; ``area = Σ_{i: mrec[i] ≠ mrec[i-1]} (mrec[i] − mrec[i-1]) · mpre[i]``; reported as
    ``100 · area / max_threshold``.

    Convention: each step of the curve is credited to the interval on its LEFT — the accuracy reached at
    ``dᵢ`` counts over ``(dᵢ₋₁, dᵢ]``. This is the toolbox's number (it exceeds the plain integral of the
    right-continuous accuracy curve by ``Σ (dᵢ − dᵢ₋₁)/n``): ``[0.05] → 100``, ``[0, 0.02, 0.05, 0.2] → 70``.
    Empty input or no success → 0.

    Args:
        distances: ADD or ADD-S distances in metres.
        max_threshold: upper end of the threshold axis (0.1 m in the YCB-Video protocol).

    Returns:
        AUC in percent, in [0, 100].

    Shape: distances (n,) → scalar
    """
    if not max_threshold > 0:
        raise ValueError(f"max_threshold must be > 0, got {max_threshold}")
    d = _distances_1d(distances)
    n = d.size
    if n == 0:
        return 0.0
    d = np.where(d <= max_threshold, d, np.inf)  # also maps nan to inf
    d = np.sort(d)
    accuracy = np.arange(1, n + 1, dtype=np.float64) / n
    ok = np.isfinite(d)
    if not ok.any():
        return 0.0
    rec, prec = d[ok], accuracy[ok]
    mrec = np.concatenate(([0.0], rec, [max_threshold]))
    mpre = np.maximum.accumulate(np.concatenate(([0.0], prec, [prec[-1]])))
    step = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    area = np.sum((mrec[step] - mrec[step - 1]) * mpre[step])
    return float(100.0 * area / max_threshold)


def accuracy_below(distances, threshold: float) -> float:
    """Share of distances strictly below ``threshold`` (e.g. ``0.1 · diameter`` or 0.02 m); nan/inf fail.

    Returns:
        a fraction in [0, 1]; 0 for empty input.

    Shape: distances (n,) → scalar
    """
    d = _distances_1d(distances)
    if d.size == 0:
        return 0.0
    return float(np.mean(np.nan_to_num(d, nan=np.inf) < threshold))


# --------------------------------------------------------------------------------------------------- VSD


def depth_to_distance(depth, K) -> np.ndarray:
    """Depth image (z along the optical axis) → distance image (Euclidean distance to the camera centre).

    ``dist(u, v) = depth · ‖((u − cx)/fx, (v − cy)/fy, 1)‖``, pixel centres at integer (u, v); 0 stays 0.

    Shape: depth (H, W) metres, K (3, 3) → (H, W) metres
    """
    depth, K = _np(depth, "depth"), _np(K, "K")
    if depth.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {depth.shape}")
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got shape {K.shape}")
    h, w = depth.shape
    x = (np.arange(w) - K[0, 2]) / K[0, 0]
    y = (np.arange(h) - K[1, 2]) / K[1, 1]
    return depth * np.sqrt(x[None, :] ** 2 + y[:, None] ** 2 + 1.0)


_VISIB_MODES = ("sixd17", "bop19")


def visibility_mask(dist_test, dist_model, delta: float, mode: str = "bop19") -> np.ndarray:
    """Pixels where a rendered model surface is visible in the test image (Hodan et al. 2016, eq. 13).

    A model pixel (``dist_model > 0``) is visible when it is not behind the test surface by more than
    ``delta``: ``dist_model − dist_test ≤ delta``. Pixels with missing test depth (``dist_test == 0``) are
    not visible in mode ``"sixd17"`` (sixd_toolkit, BOP-18) and visible in mode ``"bop19"`` (bop_toolkit).
    This is the ground-truth visibility mask ``V_gt``.

    Shape: dist_test, dist_model (H, W) → (H, W) bool
    """
    if mode not in _VISIB_MODES:
        raise ValueError(f"visibility mode must be one of {_VISIB_MODES}, got {mode!r}")
    dist_test, dist_model = _np(dist_test, "dist_test"), _np(dist_model, "dist_model")
    near_enough = dist_model - dist_test <= delta
    if mode == "sixd17":
        return near_enough & (dist_model > 0) & (dist_test > 0)
    return (near_enough | (dist_test == 0)) & (dist_model > 0)


def visibility_mask_est(dist_test, dist_est, visib_gt, delta: float, mode: str = "bop19") -> np.ndarray:
    """Visibility mask ``V_est`` of the model in the estimated pose (Hodan et al. 2016, eq. 14).

    ``V_est = visibility_mask(dist_test, dist_est) ∪ (V_gt ∩ {dist_est > 0})``: where the ground-truth
    surface is visible and the estimate covers the pixel, the estimate counts as visible even if it lies
    behind the test surface — otherwise an estimate pushed behind the scene would hide its own error.

    Shape: dist_test, dist_est, visib_gt (H, W) → (H, W) bool
    """
    visib = visibility_mask(dist_test, dist_est, delta, mode)
    return visib | (np.asarray(visib_gt, dtype=bool) & (_np(dist_est, "dist_est") > 0))


def _check_images(**images) -> list[np.ndarray]:
    arrays = [_np(v, k) for k, v in images.items()]
    shape = arrays[-1].shape
    for (name, _), a in zip(images.items(), arrays):
        if a.ndim != 2 or a.shape != shape:
            raise ValueError(f"{name} must be an (H, W) image of shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{name} must be finite and >= 0 (0 = no depth), found nan/inf or negative values")
    return arrays


def _vsd(dist_est, dist_gt, dist_test, delta, taus, cost_type, mode) -> np.ndarray:
    """VSD for each tolerance in ``taus`` (same units as the distance images)."""
    if cost_type not in ("step", "tlinear"):
        raise ValueError(f"cost_type must be 'step' or 'tlinear', got {cost_type!r}")
    taus = np.asarray(taus, dtype=np.float64).reshape(-1)
    if taus.size == 0 or np.any(taus <= 0):
        raise ValueError(f"tau values must be > 0, got {taus.tolist()}")
    visib_gt = visibility_mask(dist_test, dist_gt, delta, mode)
    visib_est = visibility_mask_est(dist_test, dist_est, visib_gt, delta, mode)
    inter = visib_gt & visib_est
    union_count = int(np.count_nonzero(visib_gt | visib_est))
    if union_count == 0:
        return np.ones_like(taus)
    outside = union_count - int(np.count_nonzero(inter))
    diffs = np.abs(dist_gt[inter] - dist_est[inter])
    if cost_type == "step":
        costs = (diffs[None, :] >= taus[:, None]).sum(axis=1)
    else:
        costs = np.minimum(diffs[None, :] / taus[:, None], 1.0).sum(axis=1)
    return (costs + outside) / union_count


def vsd_sixd17(depth_est, depth_gt, depth_test, delta: float = 0.015, tau: float = 0.02,
               cost_type: str = "step", K=None) -> float:
    """Visible Surface Discrepancy, SIXD Challenge 2017 form (Hodan et al. 2016; sixd_toolkit ``vsd``).

    ``e = (Σ_{p ∈ V_gt ∩ V_est} c(p) + |V_gt ∪ V_est| − |V_gt ∩ V_est|) / |V_gt ∪ V_est|`` with the pixel
    cost ``c = [|d_gt − d_est| ≥ τ]`` (``"step"``) or ``min(|d_gt − d_est| / τ, 1)`` (``"tlinear"``);
    visibility as :func:`visibility_mask` in mode ``"sixd17"`` (missing test depth = not visible). An empty
    union scores 1.

    Args:
        depth_est, depth_gt: depth of the model rendered at the estimated / ground-truth pose (0 = no object).
        depth_test: depth image of the test scene (0 = missing measurement).
        delta: visibility tolerance, metres (15 mm in SIXD-17).
        tau: misalignment tolerance, metres (20 mm in SIXD-17).
        cost_type: ``"step"`` (SIXD-17) or ``"tlinear"`` (the ECCVW'16 original).
        K: when given, all three images are converted to distance images first, exactly as sixd_toolkit
            does; when None, depths are compared directly.

    Returns:
        the error in [0, 1].

    Shape: depth_* (H, W) metres, K (3, 3) → scalar
    """
    d_est, d_gt, d_test = _check_images(depth_est=depth_est, depth_gt=depth_gt, depth_test=depth_test)
    if K is not None:
        d_est, d_gt, d_test = (depth_to_distance(d, K) for d in (d_est, d_gt, d_test))
    return float(_vsd(d_est, d_gt, d_test, delta, [tau], cost_type, "sixd17")[0])


def vsd_bop19(depth_est, depth_gt, depth_test, K, diameter: float, taus: Sequence[float] = BOP19_VSD_TAUS,
              delta: float = 0.015, cost_type: str = "step") -> np.ndarray:
    """Visible Surface Discrepancy, BOP-19 form (bop_toolkit ``vsd`` with ``normalized_by_diameter=True``).

    Depth images are converted to distance images with ``K``; visibility as :func:`visibility_mask` in mode
    ``"bop19"`` (missing test depth = visible); pixel distances are divided by ``diameter`` so each ``τ`` is
    relative to the object diameter. Otherwise the formula of :func:`vsd_sixd17`.

    Args:
        depth_est, depth_gt, depth_test: as in :func:`vsd_sixd17` (metres, 0 = none).
        K: 3×3 intrinsics of the images.
        diameter: object diameter, metres.
        taus: relative misalignment tolerances (BOP-19: 0.05 … 0.5).
        delta: visibility tolerance, metres (15 mm in BOP-19).
        cost_type: ``"step"`` (BOP-19) or ``"tlinear"``.

    Returns:
        one error in [0, 1] per tolerance.

    Shape: depth_* (H, W), K (3, 3), taus (T,) → (T,)
    """
    if not diameter > 0:
        raise ValueError(f"diameter must be > 0 metres, got {diameter}")
    d_est, d_gt, d_test = _check_images(depth_est=depth_est, depth_gt=depth_gt, depth_test=depth_test)
    d_est, d_gt, d_test = (depth_to_distance(d, K) for d in (d_est, d_gt, d_test))
    taus_abs = np.asarray(taus, dtype=np.float64) * diameter
    return _vsd(d_est, d_gt, d_test, delta, taus_abs, cost_type, "bop19")


#: SIXD-17 / T-LESS protocol: a VSD error below this is correct, and instances less visible are not scored.
VSD_CORRECT = 0.3
VSD_MIN_VISIB = 0.1


def tless_vsd_recall(errors, visib_fractions, threshold: float = VSD_CORRECT, min_visib: float = VSD_MIN_VISIB) -> float:
    """SIXD-17 / T-LESS recall: share of ground-truth instances with visible fraction ≥ ``min_visib`` whose
    VSD error is < ``threshold``.

    Convention: as sixd_toolkit ``eval_calc_scores`` — an instance is valid when ``visib_fract ≥ min_visib``
    and correct when ``error < threshold``; a missing estimate is an error of nan or inf (never correct).

    Returns:
        recall in [0, 1]; 0 when no instance is valid.

    Shape: errors (n,), visib_fractions (n,) → scalar
    """
    e = _np(errors, "errors").reshape(-1)
    v = _np(visib_fractions, "visib_fractions").reshape(-1)
    if e.shape != v.shape:
        raise ValueError(f"errors and visib_fractions must have the same length, got {e.size} and {v.size}")
    valid = v >= min_visib
    if not valid.any():
        return 0.0
    return float(np.mean(np.nan_to_num(e[valid], nan=np.inf) < threshold))


# ------------------------------------------------------------------------------------ rotation coverage


def _grid_angles(grid: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Geodesic angle from one rotation to every grid rotation (matrices or (w, x, y, z) quaternions)."""
    if grid.shape[1:] == (4,):
        return quaternion_angle(grid, R[None, :])
    return geodesic_angle(R[None], grid)


def _rotations(grid, R, name: str) -> tuple[torch.Tensor, torch.Tensor]:
    grid_t = torch.as_tensor(grid).detach().to(torch.float64)
    R_t = torch.as_tensor(R).detach().to(device=grid_t.device, dtype=torch.float64)
    if grid_t.ndim == 3 and grid_t.shape[1:] == (3, 3):
        item = (3, 3)
    elif grid_t.ndim == 2 and grid_t.shape[1] == 4:
        item = (4,)
    else:
        raise ValueError(f"grid_rotations must be (M, 3, 3) matrices or (M, 4) quaternions, got {tuple(grid_t.shape)}")
    if tuple(R_t.shape[-len(item):]) != item or R_t.ndim not in (len(item), len(item) + 1):
        raise ValueError(f"{name} must have shape {item} or (B, *{item}) like grid_rotations, got {tuple(R_t.shape)}")
    return grid_t, R_t.reshape(-1, *item)


def rotation_coverage(probabilities, grid_rotations, R_gt, percentiles: Sequence[float],
                      thresholds: Sequence[float], bin_tolerance: float | None = None) -> np.ndarray:
    """Rotation coverage percentile (paper, Fig. "Rotation Coverage Percentile"): for each percentile p and
    angle threshold θ, is the ground truth within θ of some rotation among the top p % most probable bins?

    The bins are sorted by probability once (descending; ties by grid index); the running minimum of the
    angle to the ground truth along that order gives, for every p, the angle from the ground truth to the
    nearest rotation in the top ``k = ⌈p/100 · M⌉`` bins. Covered ⇔ that angle ≤ ``max(θ, tolerance)``.

    Convention: the tolerance gives θ = 0 its meaning "the ground truth's own bin is in the top p %". With
    ``bin_tolerance=None`` it is the angle from the ground truth to its nearest grid rotation; a float
    (radians, e.g. half the grid step) fixes it. Angles in radians; percentiles in (0, 100].

    Args:
        probabilities: discrete rotation distribution(s) over the grid (need not be normalised).
        grid_rotations: the M grid rotations, matrices or (w, x, y, z) quaternions.
        R_gt: ground-truth rotation(s), in the same representation as ``grid_rotations``.
        percentiles: p values in percent, e.g. ``range(5, 101, 5)``.
        thresholds: angle thresholds in radians, e.g. ``np.radians([0, 10, 20])``.
        bin_tolerance: see Convention.

    Returns:
        covered flags; the leading B dimension only when the inputs are batched.

    Shape: probabilities (M,) or (B, M), grid_rotations (M, 3, 3) or (M, 4), R_gt (3, 3)/(4,) or (B, ...)
        → (P, T) or (B, P, T) bool
    """
    grid, R = _rotations(grid_rotations, R_gt, "R_gt")
    probs = torch.as_tensor(probabilities).detach().to(device=grid.device, dtype=torch.float64)
    batched = probs.ndim == 2
    probs = probs.reshape(-1, probs.shape[-1])
    m = grid.shape[0]
    if probs.shape != (R.shape[0], m):
        raise ValueError(f"probabilities must have shape ({m},) or (B, {m}) matching R_gt's batch "
                         f"({R.shape[0]}), got {tuple(torch.as_tensor(probabilities).shape)}")
    if not torch.isfinite(probs).all():
        raise ValueError("probabilities must be finite")
    p = np.asarray(percentiles, dtype=np.float64).reshape(-1)
    if p.size == 0 or np.any((p <= 0) | (p > 100)):
        raise ValueError(f"percentiles must lie in (0, 100], got {p.tolist()}")
    thr = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    if thr.size == 0 or np.any(thr < 0):
        raise ValueError(f"thresholds must be >= 0 radians, got {thr.tolist()}")
    k = np.clip(np.ceil(p / 100.0 * m - 1e-9).astype(np.int64), 1, m)
    out = np.empty((R.shape[0], p.size, thr.size), dtype=bool)
    for b in range(R.shape[0]):
        angles = _grid_angles(grid, R[b])
        order = torch.argsort(probs[b], descending=True, stable=True)
        running_min = torch.cummin(angles[order], dim=0).values.cpu().numpy()
        tol = float(angles.min()) if bin_tolerance is None else float(bin_tolerance)
        out[b] = running_min[k - 1][:, None] <= np.maximum(thr, tol)[None, :] + 1e-12
    return out if batched else out[0]


def gaussian_baseline_distribution(R_est, grid_rotations, sigma: float) -> np.ndarray:
    """The single-estimate baseline of the coverage analysis: a Gaussian in rotation angle around ``R_est``,
    ``P(bin i) ∝ exp(−θᵢ² / 2σ²)`` with ``θᵢ`` the geodesic angle from ``R_est`` to grid rotation i.

    Args:
        R_est: estimated rotation(s), same representation as ``grid_rotations``.
        grid_rotations: (M, 3, 3) matrices or (M, 4) (w, x, y, z) quaternions.
        sigma: standard deviation, radians.

    Returns:
        normalised distribution(s) over the grid (sum 1).

    Shape: R_est (3, 3)/(4,) or (B, ...) → (M,) or (B, M) float64
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0 radians, got {sigma}")
    grid, R = _rotations(grid_rotations, R_est, "R_est")
    batched = torch.as_tensor(R_est).ndim == grid.ndim
    logits = torch.stack([-_grid_angles(grid, r) ** 2 / (2.0 * sigma**2) for r in R])
    dist = torch.softmax(logits, dim=-1).cpu().numpy()
    return dist if batched else dist[0]
