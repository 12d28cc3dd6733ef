import math

import pytest
import torch

from rbpf.rotations import (
    EulerGrid,
    allocentric_to_egocentric,
    egocentric_to_allocentric,
    euler_to_matrix,
    geodesic_angle,
    markley_average,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_angle,
    quaternion_to_matrix,
    random_rotations,
    ray_rotation,
)
from rbpf.camera import project


def test_grid_sizes():
    assert EulerGrid(5).shape == (72, 37, 72) and EulerGrid(5).size == 191_808
    assert EulerGrid(15).size == 24 * 13 * 24
    with pytest.raises(ValueError, match="divide 90"):
        EulerGrid(7)


def test_index_angles_round_trip():
    grid = EulerGrid(15)
    idx = torch.arange(grid.size)
    ia, ie, ig = grid.unravel(idx)
    assert torch.equal(grid.ravel(ia, ie, ig), idx)
    ang = grid.angles(idx)
    assert ang[0].tolist() == [0.0, -math.pi / 2, 0.0]
    assert torch.allclose(ang[grid.ravel(torch.tensor(1), torch.tensor(6), torch.tensor(2))],
                          torch.tensor([math.radians(15), 0.0, math.radians(30)], dtype=torch.float64))


def test_euler_matrix_round_trip_and_known_matrix():
    g = torch.Generator().manual_seed(1)
    R = random_rotations(500, g, torch.float64)
    torch.testing.assert_close(euler_to_matrix(matrix_to_euler(R)), R)
    # azimuth 90° about camera y: object x axis goes to camera -z
    R90 = euler_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(R90 @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 0, -1], dtype=torch.float64))


def test_pole_identity():
    a, e, g = 0.3, 1.2, 2.0
    lhs = euler_to_matrix(torch.tensor([a, e, g], dtype=torch.float64))
    rhs = euler_to_matrix(torch.tensor([a + math.pi, math.pi - e, g + math.pi], dtype=torch.float64))
    torch.testing.assert_close(lhs, rhs)


def test_quaternion_round_trip_and_sign():
    g = torch.Generator().manual_seed(2)
    R = random_rotations(200, g, torch.float64)
    q = matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()
    torch.testing.assert_close(quaternion_to_matrix(q), R)
    torch.testing.assert_close(quaternion_to_matrix(-q), R)
    assert torch.allclose(quaternion_angle(q, -q), torch.zeros(200, dtype=torch.float64), atol=1e-6)


def test_geodesic_angle_known():
    R = euler_to_matrix(torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64))
    assert geodesic_angle(torch.eye(3, dtype=torch.float64), R).item() == pytest.approx(0.7)
    Rpi = euler_to_matrix(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))
    assert geodesic_angle(torch.eye(3, dtype=torch.float64), Rpi).item() == pytest.approx(math.pi)


@pytest.mark.parametrize("step", [15.0, 5.0])
def test_grid_covers_so3_within_half_bin_diagonal(step):
    grid = EulerGrid(step)
    R = random_rotations(300, torch.Generator().manual_seed(3), torch.float64)
    _, angle = grid.nearest(R)
    assert angle.max().item() <= math.radians(step) * math.sqrt(3) / 2


def test_markley_average_of_symmetric_perturbations_is_the_centre():
    g = torch.Generator().manual_seed(4)
    centre = random_rotations(1, g, torch.float64)[0]
    axes = torch.randn(20, 3, generator=g, dtype=torch.float64)
    axes = axes / axes.norm(dim=-1, keepdim=True)
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix
    d = axis_angle_to_rotation_matrix(torch.cat([axes * 0.3, -axes * 0.3]))
    q = matrix_to_quaternion(centre @ d)
    q[::3] = -q[::3]  # q and -q alike
    mean = markley_average(q, reference=matrix_to_quaternion(centre))
    assert geodesic_angle(quaternion_to_matrix(mean), centre).item() < 1e-6
    # weights pull towards the heavier sample
    w = torch.ones(40, dtype=torch.float64)
    w[0] = 100.0
    heavy = markley_average(q, w)
    assert geodesic_angle(quaternion_to_matrix(heavy), centre @ d[0]) < geodesic_angle(quaternion_to_matrix(mean), centre @ d[0])


def test_ray_rotation_maps_axis_to_ray_and_allo_ego_round_trip():
    t = torch.tensor([[0.1, -0.2, 0.8], [0.0, 0.0, 1.0]], dtype=torch.float64)
    Rr = ray_rotation(t)
    torch.testing.assert_close(Rr @ torch.tensor([0.0, 0, 1], dtype=torch.float64), t / t.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(Rr[1], torch.eye(3, dtype=torch.float64))
    R = random_rotations(2, torch.Generator().manual_seed(5), torch.float64)
    torch.testing.assert_close(allocentric_to_egocentric(egocentric_to_allocentric(R, t), t), R)


def test_allocentric_rotation_keeps_appearance_direction():
    # an object at t seen with R_ego shows the camera the same object-frame viewing direction as the
    # allocentric rotation on the optical axis: R_ego^T (-t/|t|) == R_allo^T (0, 0, -1)
    t = torch.tensor([0.3, 0.1, 0.6], dtype=torch.float64)
    R_allo = random_rotations(1, torch.Generator().manual_seed(6), torch.float64)[0]
    R_ego = allocentric_to_egocentric(R_allo, t)
    view_ego = R_ego.T @ (-t / t.norm())
    view_allo = R_allo.T @ torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    torch.testing.assert_close(view_ego, view_allo)


def test_grid_tables_made_once_per_dtype_and_device():
    grid = EulerGrid(30)
    m = grid.matrices()
    assert grid.matrices(torch.float32, "cpu") is m  # None and "cpu" are one device
    assert grid.matrices(torch.float64) is not m and grid.matrices(torch.float64).dtype == torch.float64
    assert torch.allclose(grid.matrices(torch.float64).float(), m)
    if torch.cuda.is_available():  # "cuda" is the current CUDA device: one copy, not two
        assert grid.matrices(device="cuda") is grid.matrices(device=f"cuda:{torch.cuda.current_device()}")
