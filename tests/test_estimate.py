import math

import torch

from rbpf.filter.estimate import mean_translation, rotation_estimate, rotation_summary, summary_entropy
from rbpf.rotations import EulerGrid, allocentric_to_egocentric, geodesic_angle

GRID = EulerGrid(15.0)
Q = GRID.quaternions()
R = GRID.matrices()


def _bin(ia, ie, ig):
    return int(GRID.ravel(torch.tensor(ia), torch.tensor(ie), torch.tensor(ig)))


def test_bimodal_estimate_picks_mode_near_previous():
    a, b = _bin(2, 6, 3), _bin(14, 8, 10)
    summary = torch.full((GRID.size,), 1e-9)
    summary[a], summary[b] = 0.6, 1.0  # b is the global maximum
    t = torch.tensor([0.0, 0.0, 1.0])  # on the optical axis: allocentric = egocentric
    near_a = R[a] @ R[_bin(1, 6, 0)]  # a rotation ~15° from mode a
    est = rotation_estimate(summary, Q, t, near_a, math.radians(30))
    assert geodesic_angle(est, R[a]) < math.radians(1)
    first = rotation_estimate(summary, Q, t, None, math.radians(30))
    assert geodesic_angle(first, R[b]) < math.radians(1)


def test_estimate_leaves_a_faded_mode_for_the_global_one():
    # below REFOCUS_RATIO of the global mode's mass, the neighbourhood of the previous estimate is abandoned
    from rbpf.filter.estimate import REFOCUS_RATIO

    a, b = _bin(2, 6, 3), _bin(14, 8, 10)
    summary = torch.full((GRID.size,), 1e-9)
    summary[a], summary[b] = 0.9 * REFOCUS_RATIO, 1.0
    t = torch.tensor([0.0, 0.0, 1.0])
    est = rotation_estimate(summary, Q, t, R[a], math.radians(30))
    assert geodesic_angle(est, R[b]) < math.radians(1)
    summary[a] = 1.1 * REFOCUS_RATIO  # just above: stays with the mode near the previous estimate
    est = rotation_estimate(summary, Q, t, R[a], math.radians(30))
    assert geodesic_angle(est, R[a]) < math.radians(1)


def test_estimate_is_egocentric():
    m = _bin(5, 7, 9)
    summary = torch.zeros(GRID.size)
    summary[m] = 1.0
    t = torch.tensor([0.3, -0.2, 0.8])
    est = rotation_estimate(summary, Q, t, None, math.radians(20))
    assert geodesic_angle(est, allocentric_to_egocentric(R[m], t)) < 1e-4


def test_summary_mean_and_entropy():
    d = torch.tensor([[0.5, 0.5, 0.0, 0.0], [0.0, 0.2, 0.8, 0.0]])
    assert torch.equal(rotation_summary(d), torch.tensor([0.5, 0.5, 0.8, 0.0]))
    # weighted (particles not resampled): a row of weight ~0 no longer sets the maximum; equal weights scale it
    w = torch.tensor([2.0, 1e-20])
    assert torch.allclose(rotation_summary(d, w), torch.tensor([1.0, 1.0, 0.0, 0.0]))
    assert torch.equal(rotation_summary(d, torch.ones(2)), rotation_summary(d))
    assert math.isclose(float(summary_entropy(torch.ones(8))), math.log(8), rel_tol=1e-6)
    t = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    assert torch.allclose(mean_translation(t, torch.tensor([3.0, 1.0])), torch.tensor([0.25, 0.0, 1.0]))
