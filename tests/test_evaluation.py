import math

import numpy as np
import pytest
import torch

from rbpf.evaluation import CoverageSpec, FrameRecord, evaluate_sequence, frame_coverage
from rbpf.rotations import EulerGrid, euler_to_matrix

CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * 0.05


def _pose(R=np.eye(3), t=(0, 0, 1.0)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_evaluate_sequence_hand_values():
    gt = np.stack([_pose() for _ in range(4)])
    records = [
        FrameRecord(0, np.eye(3), np.array([0, 0, 1.0]), time_s=0.5),
        FrameRecord(1, np.eye(3), np.array([0.02, 0, 1.0]), time_s=0.5),  # 2 cm off
        FrameRecord(2, np.eye(3), np.array([0.2, 0, 1.0]), time_s=0.5, reinit=True),  # 20 cm: failure
        FrameRecord(3, None, None, time_s=0.5, lost=True),
    ]
    ev = evaluate_sequence(records, gt, CUBE, diameter=0.1 * math.sqrt(3))
    m = ev.metrics
    # AUC (VOCap): successes 0 and 0.02 of 4 → 0·.25 + .02·.5 + .08·.5 = 0.05 → 50.0
    assert m["add_auc"] == pytest.approx(50.0)
    assert m["add_acc_10"] == pytest.approx(0.25)  # only the exact frame is < 1.7 cm
    assert m["n_lost"] == 1 and m["reinit_count"] == 1 and m["n_frames"] == 4
    assert m["fps"] == pytest.approx(2.0)
    # the frame without an estimate counts as inf: median of (0, 2, 20, inf) cm = 11 cm; rotations (0, 0, 0, inf)
    assert m["trans_err_cm"] == pytest.approx(11.0) and m["rot_err_deg"] == pytest.approx(0.0)
    assert np.isinf(ev.add[3])
    with pytest.raises(ValueError, match="records but"):
        evaluate_sequence(records[:2], gt, CUBE, 0.1)


def test_median_errors_score_the_visible_frames_and_count_a_missing_estimate_as_a_failure():
    """A variant that reports nothing where the object is visible is not scored on its easy frames only; a
    frame where the object is hidden is scored by neither (the detector stand-in's visibility rule)."""
    gt = np.stack([_pose() for _ in range(5)])
    R30 = euler_to_matrix(torch.tensor([[0.0, 0.0, math.radians(30.0)]], dtype=torch.float64))[0].numpy()
    tracker = [FrameRecord(0, np.eye(3), np.array([0, 0, 1.0])),
               FrameRecord(1, R30, np.array([0.01, 0, 1.0])),
               FrameRecord(2, R30, np.array([0.01, 0, 1.0])),  # hidden: a prediction, not scored
               FrameRecord(3, R30, np.array([0.01, 0, 1.0])),
               FrameRecord(4, np.eye(3), np.array([0, 0, 1.0]))]
    abstains = [FrameRecord(0, np.eye(3), np.array([0, 0, 1.0])), FrameRecord(1, None, None),
                FrameRecord(2, None, None), FrameRecord(3, None, None), FrameRecord(4, np.eye(3), np.array([0, 0, 1.0]))]
    visib = [1.0, 0.5, 0.0, 0.5, 1.0]
    m = evaluate_sequence(tracker, gt, CUBE, 0.17, visib_fract=visib, min_visib_fract=0.1).metrics
    assert m["rot_err_deg"] == pytest.approx(15.0) and m["trans_err_cm"] == pytest.approx(0.5)  # (0, 30, 30, 0)
    assert m["lost_visible_share"] == 0.0
    m = evaluate_sequence(abstains, gt, CUBE, 0.17, visib_fract=visib, min_visib_fract=0.1).metrics
    assert math.isinf(m["rot_err_deg"]) and math.isinf(m["trans_err_cm"])  # (0, inf, inf, 0)
    m = evaluate_sequence(tracker, gt, CUBE, 0.17, visib_fract=visib).metrics  # no rule: every frame
    assert m["rot_err_deg"] == pytest.approx(30.0) and m["trans_err_cm"] == pytest.approx(1.0)


def test_frame_coverage_delta_at_the_truth_covers_and_baseline_centred_covers():
    grid = EulerGrid(15)
    t = np.array([0.1, -0.05, 0.6])
    R_allo = euler_to_matrix(grid.angles(torch.tensor([777]))[0])
    R_gt = (torch.as_tensor(_ray(t)) @ R_allo).numpy()
    summary = torch.zeros(grid.size)
    summary[777] = 1.0
    spec = CoverageSpec(percentiles=(0.1, 1.0, 100.0), thresholds_deg=(0.0, 10.0))
    cov, base = frame_coverage(summary, grid, R_gt, t, R_gt, spec)
    assert cov.all() and base.all()
    # a delta 90° away from the truth is not covered at small p
    far = grid.ravel(*(torch.as_tensor(v) for v in _shift(grid, 777)))
    summary = torch.zeros(grid.size)
    summary[far] = 1.0
    cov, _ = frame_coverage(summary, grid, R_gt, t, R_gt, spec)
    assert not cov[0].any() and cov[2].all()


def _ray(t):
    from rbpf.rotations import ray_rotation
    return ray_rotation(torch.as_tensor(t, dtype=torch.float64))


def _shift(grid, idx):
    ia, ie, ig = grid.unravel(torch.tensor(idx))
    return ia + 6, ie, ig  # +90° azimuth


def test_vsd_errors_compare_distance_images_when_given_the_intrinsics():
    """Two fronto-parallel planes 19 mm apart in depth (below τ = 20 mm) are 19 mm · ‖ray‖ apart in distance:
    beyond τ wherever ‖ray‖ > 20/19 (here the right third of the image). Depths alone: error 0; distances
    (sixd_toolkit): error = the share of those pixels."""
    from rbpf.evaluation import vsd_errors

    K = np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1]])  # principal point at the top-left pixel
    h, w = 4, 60
    plane = lambda z: np.full((h, w), z)
    render_depth = lambda T: plane(T[2, 3])
    gt = np.eye(4)
    gt[2, 3] = 1.0
    rec = FrameRecord(0, np.eye(3), np.array([0.0, 0.0, 1.019]))
    test_depth = plane(1.0)
    assert vsd_errors([rec], gt[None], [test_depth], render_depth)[0] == pytest.approx(0.0)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    ray = np.sqrt((u / 100.0) ** 2 + (v / 100.0) ** 2 + 1)
    expect = float((0.019 * ray >= 0.02).mean())
    assert 0.1 < expect < 0.9
    got = vsd_errors([rec], gt[None], [test_depth], render_depth, intrinsics=K)[0]
    assert got == pytest.approx(expect)
    # no estimate: 1 either way
    assert vsd_errors([FrameRecord(0, None, None)], gt[None], [test_depth], render_depth, intrinsics=K)[0] == 1.0
