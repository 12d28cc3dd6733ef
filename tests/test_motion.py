import math

import torch
import torch.nn.functional as F

from rbpf.filter.motion import constant_velocity_prior, gaussian_taps, rotation_blur_operators, rotation_prior_blur
from rbpf.rotations import EulerGrid

GRID = EulerGrid(15.0)  # 24 x 13 x 24


def _delta(ia, ie, ig, grid=GRID):
    x = torch.zeros(1, grid.size)
    x[0, int(grid.ravel(torch.tensor(ia), torch.tensor(ie), torch.tensor(ig)))] = 1.0
    return x


def _vol(x, grid=GRID):
    return x.view(*grid.shape)


def test_constant_velocity_mean_exact():
    T = torch.tensor([[0.1, -0.2, 1.0], [0.0, 0.0, 0.5]])
    mean, prev = torch.tensor([0.1, 0.0, 1.0]), torch.tensor([0.0, 0.1, 0.9])
    out = constant_velocity_prior(T, mean, prev, 0.5, torch.zeros(3), torch.Generator().manual_seed(0))
    assert torch.allclose(out, T + 0.5 * torch.tensor([0.1, -0.1, 0.1]))


def test_constant_velocity_noise_std():
    T = torch.zeros(20000, 3)
    sigma = torch.tensor([0.01, 0.02, 0.05])
    out = constant_velocity_prior(T, torch.zeros(3), torch.zeros(3), 1.0, sigma, torch.Generator().manual_seed(0))
    assert torch.allclose(out.std(0), sigma, rtol=0.03)
    assert torch.allclose(out.mean(0), torch.zeros(3), atol=1e-3)


def test_blur_wraps_azimuth_and_inplane():
    ops = rotation_blur_operators(GRID, 15.0)
    v = _vol(rotation_prior_blur(_delta(23, 6, 23), ops))  # 345°, 0° elevation, 345°
    w1 = gaussian_taps(1.0)[4].item()  # one bin away
    w0 = gaussian_taps(1.0)[3].item()
    assert math.isclose(v[0, 6, 23].item(), w1 * w0 * w0, rel_tol=1e-5)  # azimuth 345 → 0
    assert math.isclose(v[23, 6, 0].item(), w0 * w0 * w1, rel_tol=1e-5)  # in-plane 345 → 0
    assert v[1, 6, 23] > 0 and v[23, 6, 1] > 0


def test_blur_steps_over_the_pole():
    ops = rotation_blur_operators(GRID, 15.0)
    n_e = GRID.shape[1]
    # mass at +75° spreads over +90° onto +75° of the half-turn-rolled sheet
    v = _vol(rotation_prior_blur(_delta(2, n_e - 2, 5), ops))
    assert v[2 + 12, n_e - 2, 5 + 12] > 0 and v[2 + 12, n_e - 3, 5 + 12] > 0
    # mass at the pole reaches +75° at (a, g) and at (a + 180°, g + 180°) alike
    v = _vol(rotation_prior_blur(_delta(2, n_e - 1, 5), ops))
    assert v[2, n_e - 2, 5] > 0
    assert torch.isclose(v[2, n_e - 2, 5], v[14, n_e - 2, 17], rtol=1e-5)
    # and likewise below −90°
    v = _vol(rotation_prior_blur(_delta(3, 1, 4), ops))
    assert v[15, 1, 16] > 0 and v[15, 2, 16] > 0


def test_blur_preserves_mass_and_constants():
    ops = rotation_blur_operators(GRID, 10.0)
    x = torch.rand(3, GRID.size, generator=torch.Generator().manual_seed(0))
    x[1] = 0
    x[1, -5:] = 1.0  # mass at the +90° rows
    out = rotation_prior_blur(x, ops)
    assert torch.allclose(out.sum(1), x.sum(1), rtol=1e-5)
    assert (out >= 0).all()
    uniform = rotation_prior_blur(torch.ones(1, GRID.size), ops)
    assert torch.allclose(uniform, torch.ones_like(uniform), rtol=1e-5)


def test_blur_matches_dense_conv3d_away_from_poles():
    ops = rotation_blur_operators(GRID, 12.0)
    taps = gaussian_taps(12.0 / 15.0).float()
    k3 = taps[:, None, None] * taps[None, :, None] * taps[None, None, :]
    r = (taps.numel() - 1) // 2
    x = torch.zeros(2, *GRID.shape)
    g = torch.Generator().manual_seed(3)
    x[:, :, 4:9] = torch.rand(2, GRID.shape[0], 5, GRID.shape[2], generator=g)  # elevations −30°…+30°
    padded = F.pad(x[:, None], (r, r, 0, 0, r, r), mode="circular")  # wrap azimuth and in-plane
    padded = F.pad(padded, (0, 0, r, r, 0, 0))  # zeros in elevation (never reached)
    ref = F.conv3d(padded, k3[None, None])[:, 0]
    out = rotation_prior_blur(x.view(2, -1), ops).view_as(x)
    assert torch.allclose(out, ref, atol=1e-6)
