"""Per-sequence evaluation of a tracker's estimates: ADD / ADD-S AUC, accuracy under 10 % of the diameter,
VSD recall, re-initialisations, frame rate, and the rotation-coverage-percentile curves of the paper.

Convention:
    Metres; poses object-to-camera; rotations egocentric unless named ``_allo``. A frame without an
    estimate (the tracker was lost) counts as a failure (distance ∞, VSD error 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch

from rbpf.metrics import (
    VSD_CORRECT,
    accuracy_below,
    add,
    adds,
    auc_ycbv,
    gaussian_baseline_distribution,
    rotation_coverage,
    rotation_error_sym,
    tless_vsd_recall,
    translation_error,
    vsd_sixd17,
)
from rbpf.rotations import EulerGrid, egocentric_to_allocentric

__all__ = ["FrameRecord", "CoverageSpec", "SequenceEvaluation", "frame_coverage", "evaluate_sequence", "vsd_errors",
           "match_instances", "match_below_threshold"]

#: Percentiles (in %) and angle thresholds (degrees) of the paper's rotation-coverage figure.
DEFAULT_PERCENTILES = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
DEFAULT_THRESHOLDS_DEG = (0.0, 10.0, 20.0)


@dataclass
class FrameRecord:
    """What a tracker reports for one frame.

    Shape: R (3, 3), t (3,); coverage / baseline_coverage (P, T) bool or None
    """

    im_id: int
    R: np.ndarray | None
    t: np.ndarray | None
    score: float = 0.0
    time_s: float = 0.0
    lost: bool = False
    reinit: bool = False
    coverage: np.ndarray | None = None
    baseline_coverage: np.ndarray | None = None


@dataclass(frozen=True)
class CoverageSpec:
    """Which coverage curves to compute, and the spread of the Gaussian-around-the-estimate baseline."""

    percentiles: Sequence[float] = DEFAULT_PERCENTILES
    thresholds_deg: Sequence[float] = DEFAULT_THRESHOLDS_DEG
    baseline_sigma_deg: float = 10.0


def frame_coverage(summary: torch.Tensor, grid: EulerGrid, R_gt: np.ndarray, t_ref: np.ndarray,
                   R_est: np.ndarray, spec: CoverageSpec) -> tuple[np.ndarray, np.ndarray]:
    """Coverage flags of one frame for the filter's rotation summary and for the Gaussian baseline.

    The summary distribution lives on the allocentric grid of the RoI at ``t_ref`` (the mean translation), so
    the ground truth and the estimate are converted to that frame first. Evaluation only: uses ground truth.

    Shape: summary (M,), R_gt, R_est (3, 3), t_ref (3,) → two (P, T) bool arrays
    """
    t = torch.as_tensor(np.asarray(t_ref, dtype=np.float64))
    gt_allo = egocentric_to_allocentric(torch.as_tensor(np.asarray(R_gt, dtype=np.float64)), t)
    est_allo = egocentric_to_allocentric(torch.as_tensor(np.asarray(R_est, dtype=np.float64)), t)
    grid_R = grid.matrices(torch.float64)
    thresholds = np.radians(np.asarray(spec.thresholds_deg, dtype=np.float64))
    covered = rotation_coverage(summary.detach().double().cpu(), grid_R, gt_allo, spec.percentiles, thresholds)
    baseline = gaussian_baseline_distribution(est_allo, grid_R, math.radians(spec.baseline_sigma_deg))
    covered_baseline = rotation_coverage(baseline, grid_R, gt_allo, spec.percentiles, thresholds)
    return covered, covered_baseline


def vsd_errors(records: Sequence[FrameRecord], gt_poses: np.ndarray, depth_images: Sequence[np.ndarray],
               render_depth, delta: float = 0.015, tau: float = 0.02, intrinsics=None) -> np.ndarray:
    """SIXD-17 VSD error per frame (step cost), 1 where the tracker gave no estimate.

    Args:
        render_depth: ``callable(pose 4×4) -> depth (H, W)`` rendering the object model in the frame's camera.
        intrinsics: the frames' K ((3, 3) or :class:`rbpf.camera.Intrinsics`; one for all frames or one per
            frame): the three depth images become distance images first, as sixd_toolkit does
            (:func:`rbpf.metrics.vsd_sixd17`); None compares depths directly.

    Shape: gt_poses (K, 4, 4), depth_images K × (H, W), intrinsics (3, 3) or (K, 3, 3) → (K,)
    """
    errors = np.ones(len(records))
    Ks = None
    if intrinsics is not None:  # matrices or Intrinsics, one for all frames or one per frame
        many = intrinsics if isinstance(intrinsics, (list, tuple)) else [intrinsics]
        Ks = np.asarray([getattr(k, "K", k) for k in many], dtype=np.float64).reshape(-1, 3, 3)
        Ks = np.broadcast_to(Ks, (len(records), 3, 3))
    for i, (rec, gt, depth_test) in enumerate(zip(records, gt_poses, depth_images)):
        if rec.R is None or depth_test is None:
            continue
        est = np.eye(4)
        est[:3, :3], est[:3, 3] = rec.R, rec.t
        errors[i] = vsd_sixd17(render_depth(est), render_depth(gt), depth_test, delta=delta, tau=tau,
                               K=None if Ks is None else Ks[i])
    return errors


def _distances(records: Sequence[FrameRecord], gt_poses: np.ndarray, points: np.ndarray, fn) -> np.ndarray:
    out = np.full(len(records), np.inf)
    for i, (rec, gt) in enumerate(zip(records, gt_poses)):
        if rec.R is not None:
            out[i] = fn(points, rec.R, rec.t, gt[:3, :3], gt[:3, 3])
    return out


@dataclass
class SequenceEvaluation:
    """The metrics of one sequence (``metrics``: flat scalars for tables) and per-frame arrays for plots."""

    metrics: dict
    add: np.ndarray
    adds: np.ndarray
    coverage: dict = field(default_factory=dict)


def evaluate_sequence(records: Sequence[FrameRecord], gt_poses: np.ndarray, points: np.ndarray, diameter: float,
                      visib_fract: Sequence[float] | None = None, vsd: np.ndarray | None = None,
                      spec: CoverageSpec | None = None, symmetry=None,
                      min_visib_fract: float | None = None) -> SequenceEvaluation:
    """Score a tracked sequence against its ground truth.

    Args:
        records: one :class:`FrameRecord` per evaluated frame.
        gt_poses: ground-truth object-to-camera poses of those frames.
        points: model points for ADD / ADD-S (metres, object frame).
        diameter: object diameter (metres) for the 10 %-of-diameter accuracy.
        visib_fract: visible fraction per frame (for the VSD recall's 10 % visibility rule).
        vsd: VSD errors per frame (:func:`vsd_errors`), when depth was available.
        spec: the coverage curves' percentiles and thresholds (those of the records' flags).
        symmetry: the object's :class:`rbpf.objects.Symmetry`: ``rot_err_deg`` is then the error to the nearest
            symmetric pose (:func:`rbpf.metrics.rotation_error_sym`).
        min_visib_fract: with ``visib_fract``, the median errors are taken over the frames where the object is at
            least this visible (the detector stand-in's rule, ``boxes.min_visib_fract``); None → every frame.

    Returns:
        :class:`SequenceEvaluation` whose ``metrics`` has ``add_auc``, ``adds_auc`` (×100, ≤ 10 cm),
        ``add_acc_10`` / ``adds_acc_10`` (share with distance < 0.1 · diameter), ``rot_err_deg`` /
        ``trans_err_cm`` (medians over the scored frames, see ``min_visib_fract``, a frame without an estimate
        counted as ``inf`` as the AUCs and the dataset tables count it: a variant that reports nothing where it
        is unsure is not scored on its easy frames only), ``n_frames``, ``n_lost``, ``reinit_count``, ``fps``
        and, with ``vsd``, ``vsd_recall``.

    Shape: gt_poses (K, 4, 4), points (P, 3)
    """
    gt_poses = np.asarray(gt_poses, dtype=np.float64)
    if len(records) != len(gt_poses):
        raise ValueError(f"evaluate_sequence: {len(records)} records but {len(gt_poses)} ground-truth poses")
    d_add = _distances(records, gt_poses, points, add)
    d_adds = _distances(records, gt_poses, points, adds)
    scored = range(len(records))
    if visib_fract is not None and min_visib_fract is not None:
        scored = [i for i in scored if float(visib_fract[i]) >= float(min_visib_fract)]
    rot = [math.inf if records[i].R is None else math.degrees(rotation_error_sym(records[i].R, gt_poses[i, :3, :3],
                                                                              symmetry)) for i in scored]
    trans = [math.inf if records[i].R is None else 100 * translation_error(records[i].t, gt_poses[i, :3, 3])
             for i in scored]
    total_time = sum(r.time_s for r in records)
    metrics = {
        "add_auc": auc_ycbv(d_add),
        "adds_auc": auc_ycbv(d_adds),
        "add_acc_10": accuracy_below(d_add, 0.1 * diameter),
        "adds_acc_10": accuracy_below(d_adds, 0.1 * diameter),
        "rot_err_deg": float(np.median(rot)) if rot else float("nan"),
        "trans_err_cm": float(np.median(trans)) if trans else float("nan"),
        "n_frames": len(records),
        "n_lost": int(sum(r.lost for r in records)),
        "reinit_count": int(sum(r.reinit for r in records)),
        # with a visibility rule: the share of the scored (visible) frames flagged lost, None when there are none
        "lost_visible_share": (float(np.mean([records[i].lost for i in scored])) if len(scored) else None)
        if visib_fract is not None and min_visib_fract is not None else None,
        "fps": len(records) / total_time if total_time > 0 else float("nan"),
    }
    if vsd is not None:
        visib = np.ones(len(records)) if visib_fract is None else np.asarray(visib_fract, dtype=np.float64)
        metrics["vsd_recall"] = tless_vsd_recall(vsd, visib)
    coverage = {}
    spec = spec or CoverageSpec()
    for name, attr in (("filter", "coverage"), ("gaussian_baseline", "baseline_coverage")):
        flags = [getattr(r, attr) for r in records if getattr(r, attr) is not None]
        if flags:
            share = np.mean(np.stack(flags), axis=0)  # (P, T)
            coverage[name] = {f"{thr:g}deg": share[:, j].tolist() for j, thr in enumerate(spec.thresholds_deg)}
    if coverage:
        coverage["percentiles"] = list(spec.percentiles)
    return SequenceEvaluation(metrics, d_add, d_adds, coverage)


def match_instances(estimates: Sequence[tuple | None], gt_poses: Sequence[np.ndarray], points: np.ndarray) -> list[int | None]:
    """Which target's estimate scores each ground-truth instance of one object in one image.

    Greedy in order of decreasing score, as the BOP evaluation matches, but with no error threshold (the AUCs
    integrate over thresholds), once for ADD, ADD-S and the rotation error: each target's estimate takes the
    not yet matched instance with the smallest ADD-S distance (symmetry-blind identity); an instance left
    without an estimate is a failure, an estimate left without an instance is not scored. VSD matches on its
    own error below its threshold instead (:func:`match_below_threshold`).

    Args:
        estimates: per target ``(R (3, 3), t (3,), score)`` or None (no estimate in this image).
        gt_poses: per instance the object-to-camera pose (4, 4).
        points: model points (P, 3), metres.

    Returns:
        per instance the index of its target in ``estimates``, or None.
    """
    order = sorted((i for i, e in enumerate(estimates) if e is not None), key=lambda i: -float(estimates[i][2]))
    match: list[int | None] = [None] * len(gt_poses)
    for i in order:
        R, t, _ = estimates[i]
        free = [g for g in range(len(gt_poses)) if match[g] is None]
        if not free:
            break
        d = [adds(points, R, t, gt_poses[g][:3, :3], gt_poses[g][:3, 3]) for g in free]
        match[free[int(np.argmin(d))]] = i
    return match


def match_below_threshold(errors: np.ndarray, scores: Sequence[float], threshold: float = VSD_CORRECT,
                          valid: Sequence[bool] | None = None) -> tuple[list[int | None], np.ndarray]:
    """Estimates matched to ground-truth instances as sixd_toolkit / bop_toolkit ``match_poses`` match them for
    one error (e.g. VSD), and the error each instance is then scored with.

    In order of decreasing score, only the ``n_gt`` best estimates, each estimate takes the valid, not yet matched
    instance with the smallest error below ``threshold``. A matched instance is scored with its estimate's error;
    an unmatched one with the smallest error of the kept estimates that matched nothing (never below
    ``threshold`` for a valid instance: such an estimate would have taken it), 1 without one.

    Args:
        errors: ``errors[e, g]``, estimate ``e`` against instance ``g``.
        scores: per estimate its confidence.
        threshold: the error below which a match is correct (default: VSD's, :data:`rbpf.metrics.VSD_CORRECT`).
        valid: per instance whether it is scored (sixd: visible fraction ≥ 0.1); invalid ones are never matched.

    Returns:
        per instance the index of its estimate or None, and per instance its error.

    Shape: errors (E, G), scores (E,) → G, (G,)
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 2 or errors.shape[0] != len(scores):
        raise ValueError(f"errors must be (estimates, instances) with one row per score ({len(scores)}), "
                         f"got shape {errors.shape}")
    n_gt = errors.shape[1]
    valid = np.ones(n_gt, bool) if valid is None else np.asarray(valid, bool)
    if valid.shape != (n_gt,):
        raise ValueError(f"valid must have one flag per instance ({n_gt}), got shape {valid.shape}")
    kept = sorted(range(len(scores)), key=lambda e: -float(scores[e]))[:n_gt]
    match: list[int | None] = [None] * n_gt
    used = set()
    for e in kept:
        free = [g for g in range(n_gt) if valid[g] and match[g] is None and errors[e, g] < threshold]
        if free:
            g = min(free, key=lambda g: errors[e, g])
            match[g] = e
            used.add(e)
    left = [e for e in kept if e not in used]
    scored = np.array([errors[match[g], g] if match[g] is not None else
                       (min(errors[e, g] for e in left) if left else 1.0) for g in range(n_gt)])
    return match, scored
