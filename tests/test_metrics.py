"""Tests of rbpf.metrics against hand-computed values."""

import math

import numpy as np
import pytest
import torch

from rbpf import metrics as M
from rbpf.rotations import EulerGrid, matrix_to_quaternion, random_rotations

CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
I3 = np.eye(3)
ZERO = np.zeros(3)


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


# ----------------------------------------------------------------------------------------- ADD / ADD-S


def test_transform_points_batched():
    pts = np.array([[1.0, 0.0, 0.0]])
    out = M.transform_points(pts, np.stack([I3, RZ90]), np.array([[0, 0, 1.0], [0, 0, 2.0]]))
    assert out.shape == (2, 1, 3)
    np.testing.assert_allclose(out[:, 0], [[1, 0, 1], [0, 1, 2]], atol=1e-12)


def test_cube_rotated_90_about_z():
    # (x, y, z) -> (-y, x, z): every corner moves by sqrt((x+y)^2 + (x-y)^2) = 2; the set maps onto itself.
    assert M.add(CUBE, RZ90, ZERO, I3, ZERO) == pytest.approx(2.0, abs=1e-12)
    assert M.adds(CUBE, RZ90, ZERO, I3, ZERO) == pytest.approx(0.0, abs=1e-12)


def test_translation_offset():
    t = np.array([0.1, 0.0, 0.0])
    assert M.add(CUBE, I3, t, I3, ZERO) == pytest.approx(0.1)
    assert M.adds(CUBE, I3, t, I3, ZERO) == pytest.approx(0.1)
    assert M.translation_error(t, ZERO) == pytest.approx(0.1)


def test_add_adds_batched_and_torch():
    R = torch.as_tensor(np.stack([RZ90, I3]))
    t = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]], dtype=torch.float64)
    np.testing.assert_allclose(M.add(CUBE, R, t, I3, ZERO), [2.0, 0.1], atol=1e-12)
    np.testing.assert_allclose(M.adds(CUBE, R, t, I3, ZERO), [0.0, 0.1], atol=1e-12)


def test_adds_is_nearest_neighbour_not_correspondence():
    # Two points on the x axis; the estimate swaps them and shifts by 0.5: nearest distances 0.5 and 0.5.
    pts = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    R_flip = np.diag([-1.0, -1.0, 1.0])
    t = np.array([0.5, 0.0, 0.0])
    assert M.adds(pts, R_flip, t, I3, ZERO) == pytest.approx(0.5)
    # ADD: (-1,0,0)->(1.5,0,0): 2.5; (1,0,0)->(-0.5,0,0): 1.5 → mean 2.0
    assert M.add(pts, R_flip, t, I3, ZERO) == pytest.approx(2.0)


def test_rotation_error():
    assert M.rotation_error(RZ90, I3) == pytest.approx(math.pi / 2)
    assert M.rotation_error(rot_x(0.3), rot_x(-0.2)) == pytest.approx(0.5)
    assert M.rotation_error(rot_x(math.pi), I3) == pytest.approx(math.pi)
    np.testing.assert_allclose(M.rotation_error(np.stack([rot_x(1e-7), I3]), I3), [1e-7, 0.0], atol=1e-12)


def _rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])


def test_rotation_error_sym_hand_values():
    """An estimate 170° about z from the truth: 170° without symmetry, 10° with the order-2 symmetry about z,
    0° with a continuous one about z; a 30° tilt about x stays 30° under both."""
    from rbpf.objects import Symmetry

    two = Symmetry.from_spec({"kind": "discrete", "axis": [0, 0, 1], "order": 2})
    free = Symmetry.from_spec({"kind": "continuous", "axis": [0, 0, 1]})
    R_gt, R_est = np.eye(3), _rz(170)
    assert math.degrees(M.rotation_error_sym(R_est, R_gt)) == pytest.approx(170, abs=1e-9)
    assert math.degrees(M.rotation_error_sym(R_est, R_gt, two)) == pytest.approx(10, abs=1e-9)
    assert math.degrees(M.rotation_error_sym(R_est, R_gt, free)) == pytest.approx(0, abs=1e-6)
    a = math.radians(30)
    tilt = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    batch = M.rotation_error_sym(np.stack([R_est, tilt]), np.stack([R_gt, R_gt]), two)
    assert np.degrees(batch) == pytest.approx([10, 30], abs=1e-9)
    assert math.degrees(M.rotation_error_sym(tilt, R_gt, free)) == pytest.approx(30, abs=1e-6)
    # a continuous symmetry with a half-turn across its axis (BOP declares both for e.g. T-LESS cylinders): an
    # estimate upside down (170° about x) is 10° off with the flip, 170° with the axis alone
    from rbpf.objects import Symmetry as Sym

    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    both = Sym("continuous", np.stack([np.eye(4), flip]), np.array([0.0, 0, 1]), np.zeros(3))
    b = math.radians(170)
    upside = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    assert math.degrees(M.rotation_error_sym(upside, R_gt, free)) == pytest.approx(170, abs=1e-6)
    assert math.degrees(M.rotation_error_sym(upside, R_gt, both)) == pytest.approx(10, abs=1e-6)
    assert math.degrees(M.rotation_error_sym(tilt, R_gt, both)) == pytest.approx(30, abs=1e-6)


def test_bad_pose_shapes():
    with pytest.raises(ValueError, match="t_est"):
        M.add(CUBE, I3, np.zeros(2), I3, ZERO)
    with pytest.raises(ValueError, match="points"):
        M.adds(np.zeros((0, 3)), I3, ZERO, I3, ZERO)


# ------------------------------------------------------------------------------------------------ AUC


def test_auc_hand_values():
    # mrec = [0, 0, .02, .05, .1], mpre = [0, .25, .5, .75, .75] → .02·.5 + .03·.75 + .05·.75 = .07 → 70
    assert M.auc_ycbv([0.0, 0.02, 0.05, 0.2]) == pytest.approx(70.0)
    assert M.auc_ycbv([0.2, 0.05, 0.0, 0.02]) == pytest.approx(70.0)  # order does not matter
    assert M.auc_ycbv([0.05]) == pytest.approx(100.0)
    # two values: mrec [0, .02, .08, .1], mpre [0, .5, 1, 1] → .01 + .06 + .02 = .09 → 90
    assert M.auc_ycbv([0.08, 0.02]) == pytest.approx(90.0)


def test_auc_failures():
    assert M.auc_ycbv([]) == 0.0
    assert M.auc_ycbv([0.11, 0.5, np.inf]) == 0.0
    # nan and inf are failures that still count in n: same as 0.2 in the 70 example
    assert M.auc_ycbv([0.0, 0.02, 0.05, np.nan]) == pytest.approx(70.0)
    assert M.auc_ycbv([0.0, 0.02, 0.05, np.inf]) == pytest.approx(70.0)
    # exactly at the threshold is a success
    assert M.auc_ycbv([0.1]) == pytest.approx(100.0)
    with pytest.raises(ValueError, match="distances"):
        M.auc_ycbv([-0.01])


def test_auc_custom_threshold():
    # max 0.2: [0.05] → mrec [0, .05, .2], mpre [0, 1, 1] → .2 / .2 → 100; [0.15, 0.3] → (.15·.5 + .05·.5)/.2 = 50
    assert M.auc_ycbv([0.05], max_threshold=0.2) == pytest.approx(100.0)
    assert M.auc_ycbv([0.15, 0.3], max_threshold=0.2) == pytest.approx(50.0)


def test_accuracy_below():
    assert M.accuracy_below([0.0, 0.01, 0.02, np.nan], 0.02) == pytest.approx(0.5)
    assert M.accuracy_below([], 0.02) == 0.0


# ------------------------------------------------------------------------------------------------ VSD

H = W = 8
BG = 2.0  # background wall of the test scene


def square(rows, cols, depth):
    d = np.zeros((H, W))
    d[rows[0]:rows[1], cols[0]:cols[1]] = depth
    return d


def scene(*objects):
    """Test depth image: background wall with object depths pasted over it."""
    test = np.full((H, W), BG)
    for obj in objects:
        test = np.where(obj > 0, np.minimum(test, np.where(obj > 0, obj, np.inf)), test)
    return test


def test_vsd_identical_is_zero():
    gt = square((0, 4), (0, 4), 1.0)
    assert M.vsd_sixd17(gt, gt, scene(gt)) == 0.0
    assert M.vsd_sixd17(gt, gt, scene(gt), cost_type="tlinear") == 0.0


def test_vsd_shift_beyond_tau_is_one():
    gt = square((0, 4), (0, 4), 1.0)
    est = np.where(gt > 0, gt + 0.05, 0.0)  # behind the test surface: visible through V_gt ∩ mask_est
    assert M.vsd_sixd17(est, gt, scene(gt), tau=0.02) == pytest.approx(1.0)
    # tlinear with a 1 cm shift: cost 0.01 / 0.02 = 0.5 everywhere
    est = np.where(gt > 0, gt + 0.01, 0.0)
    assert M.vsd_sixd17(est, gt, scene(gt), tau=0.02, cost_type="tlinear") == pytest.approx(0.5)
    # 3 cm behind the test surface (> delta): only V_gt ∩ mask_est makes the estimate visible, and the
    # tlinear cost 0.03 / 0.06 = 0.5 is then paid on every pixel (without that rule: union 16, inter 0 → 1)
    est = np.where(gt > 0, gt + 0.03, 0.0)
    assert M.vsd_sixd17(est, gt, scene(gt), tau=0.06, cost_type="tlinear") == pytest.approx(0.5)
    # step cost at exactly tau counts as a mismatch (>= tau)
    est = np.where(gt > 0, gt + 0.25, 0.0)
    assert M.vsd_sixd17(est, gt, scene(gt), tau=0.25, delta=0.015) == pytest.approx(1.0)


def test_vsd_partial_overlap():
    # 4x4 squares shifted by 2 columns, same depth: V_gt = 16, V_est = 16 (its extra part is in front of the
    # wall), intersection 8 with zero cost → e = (0 + 24 - 8) / 24 = 2/3
    gt = square((0, 4), (0, 4), 1.0)
    est = square((0, 4), (2, 6), 1.0)
    assert M.vsd_sixd17(est, gt, scene(gt)) == pytest.approx(2.0 / 3.0)


def test_vsd_occluded_ground_truth():
    # Occluder at 0.5 m over the left two columns of the gt square: V_gt = right 8 pixels (cols 2, 3).
    # The estimate covers the same square; it matches in column 2 and is 5 cm off in columns 0, 1, 3.
    # Occluded columns are not in V_est (1.05 - 0.5 > delta, outside V_gt) → union = inter = 8 pixels,
    # cost 1 in column 3 only → e = 4 / 8 = 0.5 (using all 16 pixels would give 12/16 = 0.75).
    gt = square((0, 4), (0, 4), 1.0)
    occluder = square((0, 4), (0, 2), 0.5)
    est = np.where(gt > 0, 1.05, 0.0)
    est[0:4, 2] = 1.0
    test = scene(gt, occluder)
    visib_gt = M.visibility_mask(test, gt, 0.015, mode="sixd17")
    assert visib_gt.sum() == 8 and not visib_gt[:, :2].any()
    assert M.vsd_sixd17(est, gt, test) == pytest.approx(0.5)


def test_vsd_estimate_hidden_behind_occluder():
    # gt visible (no occluder); estimate shifted right by 2 columns where a 0.5 m occluder hides it:
    # V_gt = 16; V_est = its 8 pixels over the gt (V_gt ∩ mask_est) — its 8 pixels behind the occluder are
    # hidden → union 16, inter 8, cost 0 → e = 8 / 16 = 0.5
    gt = square((0, 4), (0, 4), 1.0)
    est = square((0, 4), (2, 6), 1.0)
    occluder = square((0, 4), (4, 6), 0.5)
    assert M.vsd_sixd17(est, gt, scene(gt, occluder)) == pytest.approx(0.5)


K_TEST = np.array([[50.0, 0.0, 3.5], [0.0, 50.0, 3.5], [0.0, 0.0, 1.0]])


def test_depth_to_distance():
    K = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    depth = np.zeros((3, 3))
    depth[2, 2], depth[0, 0], depth[0, 2] = 1.0, 2.0, 1.0
    dist = M.depth_to_distance(depth, K)
    assert dist[2, 2] == pytest.approx(3.0)  # ‖(2, 2, 1)‖
    assert dist[0, 0] == pytest.approx(2.0)  # principal point
    assert dist[0, 2] == pytest.approx(math.sqrt(5.0))
    assert dist[1, 1] == 0.0


def test_vsd_bop19_matches_sixd17_without_missing_depth():
    gt = square((0, 4), (0, 4), 1.0)
    est = square((0, 4), (2, 6), 1.01)
    occluder = square((2, 4), (0, 2), 0.5)
    test = scene(gt, occluder)
    diameter = 0.2
    e_sixd = M.vsd_sixd17(est, gt, test, tau=0.02, K=K_TEST)
    e_bop = M.vsd_bop19(est, gt, test, K_TEST, diameter, taus=[0.02 / diameter])
    assert e_bop.shape == (1,)
    assert e_bop[0] == pytest.approx(e_sixd)
    # hand value: V_gt = 16 − 4 occluded = 12; V_est = all 16 estimate pixels (cols 4, 5 in front of the
    # wall, cols 2, 3 within delta of the gt surface); inter = cols 2, 3 = 8 px with a distance error of
    # 1 cm · ‖ray‖ < 1.01 cm < τ → cost 0; union 20 → e = (0 + 20 − 8) / 20 = 0.6
    assert e_sixd == pytest.approx(0.6)
    # without K (depths compared directly) the same here
    assert M.vsd_sixd17(est, gt, test, tau=0.02) == pytest.approx(0.6)


def test_vsd_missing_depth_modes_differ():
    # 4 gt pixels have no test depth; the estimate is 5 cm off exactly there.
    gt = square((0, 4), (0, 4), 1.0)
    est = gt.copy()
    est[0:2, 0:2] = 1.05
    test = scene(gt)
    test[0:2, 0:2] = 0.0
    # SIXD-17: missing depth = not visible → those pixels are ignored → 0
    assert M.vsd_sixd17(est, gt, test) == pytest.approx(0.0)
    # BOP-19: missing depth = visible → 4 of 16 mismatched → 0.25 (τ = 0.1·diameter = 2 cm)
    errors = M.vsd_bop19(est, gt, test, K_TEST, diameter=0.2, taus=[0.1, 0.5])
    # at τ = 0.5·0.2 = 10 cm the 5 cm offset passes (distances at 1.05 differ a bit from depth, < 10 cm)
    np.testing.assert_allclose(errors, [0.25, 0.0])


def test_vsd_default_taus_and_empty_union():
    gt = square((0, 4), (0, 4), 1.0)
    errors = M.vsd_bop19(gt, gt, scene(gt), K_TEST, diameter=0.1)
    assert errors.shape == (len(M.BOP19_VSD_TAUS),) and np.all(errors == 0.0)
    empty = np.zeros((H, W))
    assert M.vsd_sixd17(empty, empty, scene()) == 1.0


def test_vsd_bad_input():
    gt = square((0, 4), (0, 4), 1.0)
    with pytest.raises(ValueError, match="depth_test"):
        M.vsd_sixd17(gt, gt, np.full((H, W), np.nan))
    with pytest.raises(ValueError, match="depth_est"):
        M.vsd_sixd17(gt[:4], gt, gt)
    with pytest.raises(ValueError, match="cost_type"):
        M.vsd_sixd17(gt, gt, gt, cost_type="linear")


def test_tless_vsd_recall():
    errors = [0.1, 0.29, 0.3, 0.5, np.nan, 0.0]
    visib = [0.5, 0.1, 0.9, 0.2, 0.3, 0.05]
    # valid: first five (visib >= 0.1); correct (< 0.3): 0.1, 0.29 → 2 / 5
    assert M.tless_vsd_recall(errors, visib) == pytest.approx(0.4)
    assert M.tless_vsd_recall(errors, visib, min_visib=0.6) == pytest.approx(0.0)  # only 0.3, not < 0.3
    assert M.tless_vsd_recall([0.1], [0.0]) == 0.0
    with pytest.raises(ValueError, match="same length"):
        M.tless_vsd_recall([0.1, 0.2], [0.5])


# ---------------------------------------------------------------------------------- rotation coverage

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def small_grid():
    return random_rotations(400, torch.Generator().manual_seed(0), dtype=torch.float64)


def test_coverage_delta_at_gt(small_grid):
    j = 123
    probs = torch.zeros(len(small_grid), dtype=torch.float64)
    probs[j] = 1.0
    cov = M.rotation_coverage(probs, small_grid, small_grid[j], [0.25, 1, 50, 100], np.radians([0, 10, 20]))
    assert cov.shape == (4, 3) and cov.all()
    # the same with quaternions
    q = matrix_to_quaternion(small_grid)
    assert M.rotation_coverage(probs, q, q[j], [0.25, 100], [0.0]).all()


def test_coverage_delta_away_from_gt(small_grid):
    # all mass on a bin 90° away from the ground truth: not covered at small p for any threshold ≤ 20°
    gt = torch.as_tensor(I3)
    far = torch.as_tensor(RZ90)
    grid = torch.cat([far[None], gt[None], small_grid])
    probs = torch.zeros(len(grid), dtype=torch.float64)
    probs[0] = 1.0
    cov = M.rotation_coverage(probs, grid, gt, [0.1, 100], np.radians([0, 10, 20]))
    assert not cov[0].any() and cov[1].all()


def test_coverage_uniform_is_about_p(small_grid):
    # uniform probabilities: ties are broken by grid index, so gt = bin j is covered at threshold 0
    # exactly when j < ceil(p/100 · M); over all j the coverage at p is p %.
    m = len(small_grid)
    probs = torch.ones(m, m, dtype=torch.float64)
    cov = M.rotation_coverage(probs, small_grid, small_grid, [10, 50, 100], [0.0])
    assert cov.shape == (m, 3, 1)
    np.testing.assert_allclose(cov[:, :, 0].mean(axis=0), [0.1, 0.5, 1.0])
    assert cov[39, 0, 0] and not cov[40, 0, 0]


def test_coverage_threshold_and_fixed_tolerance():
    # grid: identity, rotations about x by 5°, 15°, 40°; probabilities favour 40° then 15°.
    grid = torch.as_tensor(np.stack([rot_x(0.0), rot_x(5 * DEG), rot_x(15 * DEG), rot_x(40 * DEG)]))
    probs = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    gt = torch.as_tensor(rot_x(2 * DEG))  # nearest bin: identity at 2°
    # top 25% = {40°}: 38° away; top 50% adds 15°: 13° away; top 75% adds 5°: 3° away; 100%: 2° away
    cov = M.rotation_coverage(probs, grid, gt, [25, 50, 75, 100], np.radians([0, 10, 20]))
    expected = np.array([[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1]], dtype=bool)
    np.testing.assert_array_equal(cov, expected)
    # a fixed 3.5° bin tolerance makes threshold 0 succeed at 75 %
    cov = M.rotation_coverage(probs, grid, gt, [50, 75], [0.0], bin_tolerance=3.5 * DEG)
    np.testing.assert_array_equal(cov[:, 0], [False, True])


def test_gaussian_baseline_distribution(small_grid):
    sigma = 10 * DEG
    j = 7
    dist = M.gaussian_baseline_distribution(small_grid[j], small_grid, sigma)
    assert dist.shape == (len(small_grid),) and dist.sum() == pytest.approx(1.0)
    assert int(np.argmax(dist)) == j
    angles = M.rotation_error(small_grid[j].numpy(), small_grid.numpy())
    i = int(np.argsort(angles)[1])  # second-nearest bin: ratio exp(-θ²/2σ²) to the peak
    assert dist[i] / dist[j] == pytest.approx(math.exp(-angles[i] ** 2 / (2 * sigma**2)))
    cov = M.rotation_coverage(dist, small_grid, small_grid[j], [0.25, 5], np.radians([0, 10, 20]))
    assert cov.all()
    batch = M.gaussian_baseline_distribution(small_grid[:3], small_grid, sigma)
    assert batch.shape == (3, len(small_grid))
    np.testing.assert_allclose(batch[2], M.gaussian_baseline_distribution(small_grid[2], small_grid, sigma))


def test_coverage_full_euler_grid():
    # The real 5° grid (M = 191,808): a Gaussian baseline at an off-grid ground truth covers it at 0°
    # (its nearest bin is the most probable) from the smallest percentile on.
    grid = EulerGrid(5.0)
    R = grid.matrices(torch.float64)
    gt = torch.as_tensor(rot_x(0.3) @ RZ90 @ rot_x(1.1))
    dist = M.gaussian_baseline_distribution(gt, R, 15 * DEG)
    cov = M.rotation_coverage(dist, R, gt, [0.001, 1, 10], np.radians([0, 10, 20]))
    assert cov.all()
    flipped = M.gaussian_baseline_distribution(gt @ torch.as_tensor(np.diag([1.0, -1.0, -1.0])), R, 5 * DEG)
    cov = M.rotation_coverage(flipped, R, gt, [0.001, 100], np.radians([0, 20]))
    assert not cov[0].any() and cov[1].all()


def test_coverage_bad_input(small_grid):
    with pytest.raises(ValueError, match="percentiles"):
        M.rotation_coverage(torch.ones(400), small_grid, small_grid[0], [0.0], [0.0])
    with pytest.raises(ValueError, match="probabilities"):
        M.rotation_coverage(torch.ones(10), small_grid, small_grid[0], [10], [0.0])
    with pytest.raises(ValueError, match="grid_rotations"):
        M.rotation_coverage(torch.ones(10), torch.ones(10, 3), small_grid[0], [10], [0.0])
