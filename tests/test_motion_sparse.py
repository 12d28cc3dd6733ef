"""The windowed (support-only) rotation blur against the dense products it replaces."""

import pytest
import torch

import rbpf.filter.motion as motion
from rbpf.filter.motion import rotation_blur_operators, rotation_prior_blur
from rbpf.rotations import EulerGrid

GRIDS = {"5deg": EulerGrid(5.0), "15deg": EulerGrid(15.0)}


def _box(grid, centre, half, generator, fill=0.7):
    """One distribution: random mass (a share ``1 − fill`` of it zero) on the bins within ``half`` bins of
    ``centre`` per axis, wrapping in azimuth and in-plane angle, clipped in elevation.

    Shape: → (M,)
    """
    n_a, n_e, n_g = grid.shape
    ia = torch.arange(centre[0] - half[0], centre[0] + half[0] + 1) % n_a
    ie = torch.arange(centre[1] - half[1], centre[1] + half[1] + 1).clamp(0, n_e - 1).unique()
    ig = torch.arange(centre[2] - half[2], centre[2] + half[2] + 1) % n_g
    v = torch.zeros(*grid.shape)
    shape = (len(ia), len(ie), len(ig))
    values = torch.rand(shape, generator=generator) * (torch.rand(shape, generator=generator) < fill)
    v[ia[:, None, None], ie[None, :, None], ig[None, None, :]] = values
    return v.flatten()


def _blur_both(x, ops, monkeypatch, expect_windowed):
    """The blur as the filter calls it (``out=``, ``workspace=``), and the dense products on the same input;
    checks which path ran."""
    calls = []
    dense = motion._dense_blur
    windowed = motion._windowed_blur
    monkeypatch.setattr(motion, "_dense_blur", lambda d, *a, **k: calls.append("dense") or dense(d, *a, **k))
    monkeypatch.setattr(motion, "_windowed_blur", lambda *a: windowed(*a) and not calls.append("windowed"))
    U, M = x.shape
    out = torch.full((U + 1, M), float("nan"))[:U]  # stale contents must all be overwritten
    workspace = torch.empty((U + 1) * M)
    got = rotation_prior_blur(x, ops, out=out, workspace=workspace)
    assert got is out
    assert ("windowed" in calls) == expect_windowed
    return got, dense(x, ops)


def _assert_same(got, ref, x):
    assert torch.isfinite(got).all()
    assert (got - ref).abs().max() <= 1e-6 * ref.abs().max().clamp_min(1e-30)
    assert (got[ref == 0] == 0).all()  # exact zeros outside the support stay exact
    assert torch.allclose(got.sum(1), x.sum(1), rtol=1e-5)  # mass restored


@pytest.mark.parametrize("grid_name", GRIDS)
@pytest.mark.parametrize("sigma_deg", [5.0, 15.0])
def test_sparse_support_wrapping_azimuth_and_inplane(grid_name, sigma_deg, monkeypatch):
    grid = GRIDS[grid_name]
    n_a, n_e, n_g = grid.shape
    ops = rotation_blur_operators(grid, sigma_deg)
    g = torch.Generator().manual_seed(0)
    x = torch.stack([
        _box(grid, (0, n_e // 2, 0), (1, 1, 1), g, fill=1.0),  # across azimuth 0/360 and in-plane 0/360
        _box(grid, (n_a - 1, n_e // 2 + 1, n_g - 2), (2, 1, 2), g),
        _box(grid, (1, n_e // 2 - 1, n_g - 1), (1, 2, 1), g),
    ])
    got, ref = _blur_both(x, ops, monkeypatch, expect_windowed=True)
    _assert_same(got, ref, x)
    # the first one's blur reaches r bins beyond its support on both sides of 0/360, on both periodic axes
    v, r = got.view(-1, *grid.shape)[0], ops.radius
    assert v[n_a - 1 - r].sum() > 0 and v[1 + r].sum() > 0
    assert v[:, :, n_g - 1 - r].sum() > 0 and v[:, :, 1 + r].sum() > 0


@pytest.mark.parametrize("grid_name", GRIDS)
@pytest.mark.parametrize("sigma_deg", [0.0, 5.0, 15.0])
def test_sparse_support_touching_the_poles(grid_name, sigma_deg, monkeypatch):
    grid = GRIDS[grid_name]
    n_a, n_e, n_g = grid.shape
    ops = rotation_blur_operators(grid, sigma_deg)
    g = torch.Generator().manual_seed(1)
    x = torch.stack([
        _box(grid, (3, n_e - 1, 4), (1, 1, 1), g),  # on the +90° row
        _box(grid, (n_a - 1, 0, 1), (1, 1, 2), g),  # on the −90° row, wrapping in azimuth
        _box(grid, (5, n_e - 2, n_g - 1), (1, 0, 1), g, fill=1.0),  # next to the +90° row
    ])
    got, ref = _blur_both(x, ops, monkeypatch, expect_windowed=True)
    _assert_same(got, ref, x)
    if sigma_deg > 0:  # mass crossed the pole onto the half-turn-rolled sheet
        v = got.view(-1, *grid.shape)
        assert v[0, (3 + n_a // 2) % n_a, n_e - 1 - ops.radius:, (4 + n_g // 2) % n_g].sum() > 0


@pytest.mark.parametrize("grid_name", GRIDS)
def test_both_poles_in_one_batch(grid_name, monkeypatch):
    grid = GRIDS[grid_name]
    n_a, n_e, n_g = grid.shape
    ops = rotation_blur_operators(grid, 10.0)
    g = torch.Generator().manual_seed(2)
    x = torch.stack([_box(grid, (2, 0, 2), (1, 1, 1), g), _box(grid, (4, n_e - 1, 3), (1, 1, 1), g)])
    got, ref = _blur_both(x, ops, monkeypatch, expect_windowed=True)
    _assert_same(got, ref, x)


@pytest.mark.parametrize("grid_name", GRIDS)
def test_dense_random_input_takes_the_dense_products(grid_name, monkeypatch):
    grid = GRIDS[grid_name]
    ops = rotation_blur_operators(grid, 5.0)
    x = torch.rand(3, grid.size, generator=torch.Generator().manual_seed(3))
    got, ref = _blur_both(x, ops, monkeypatch, expect_windowed=False)
    assert torch.equal(got, ref)


@pytest.mark.parametrize("grid_name", GRIDS)
def test_mixed_batch_wide_sparse_and_all_zero_rows(grid_name, monkeypatch):
    grid = GRIDS[grid_name]
    n_a, n_e, n_g = grid.shape
    ops = rotation_blur_operators(grid, 5.0)
    g = torch.Generator().manual_seed(4)
    wide = torch.zeros(*grid.shape)
    wide[:, n_e // 2] = torch.rand(n_a, n_g, generator=g)  # every azimuth
    x = torch.stack([torch.zeros(grid.size), _box(grid, (7, n_e // 2, 9), (1, 1, 1), g), wide.flatten(),
                     torch.zeros(grid.size)])
    got, ref = _blur_both(x, ops, monkeypatch, expect_windowed=True)
    _assert_same(got, ref, x)
    assert (got[0] == 0).all() and (got[3] == 0).all()


@pytest.mark.parametrize("grid_name", GRIDS)
def test_windowed_rows_in_batches_one_too_wide_for_its_box(grid_name, monkeypatch):
    """Two rows a batch: each batch shares its own elevation / in-plane windows; the batch whose rows lie far
    apart in elevation and in-plane angle exceeds the box limit and falls back to the dense products, the
    others stay windowed, and all together equal the dense blur."""
    grid = GRIDS[grid_name]
    n_a, n_e, n_g = grid.shape
    monkeypatch.setattr(motion, "_WINDOW_ROWS", 2)
    ops = rotation_blur_operators(grid, 5.0)
    g = torch.Generator().manual_seed(8)
    r = ops.radius
    wide_a = (n_a // 2 - 2 * r - 1) // 2  # the widest azimuth support that still takes the windowed blur
    # rows 2 and 3: near opposite poles, in-plane supports a third of a turn apart → a shared box > 1/3 grid
    rows = [_box(grid, (3, n_e // 2, 4), (1, 1, 1), g), _box(grid, (9, n_e // 2 + 1, 6), (1, 1, 1), g),
            _box(grid, (20, 1, 2), (wide_a, 1, 1), g, fill=1.0),
            _box(grid, (21, n_e - 2, n_g // 2 + 2), (1, 1, n_g // 9), g, fill=1.0),
            torch.zeros(grid.size), _box(grid, (n_a - 2, n_e // 3, n_g - 1), (1, 1, 1), g)]
    x = torch.stack(rows)
    calls = []
    windowed = motion._windowed_blur
    monkeypatch.setattr(motion, "_windowed_blur", lambda *a: calls.append(windowed(*a)) or calls[-1])
    out = torch.full_like(x, float("nan"))
    got = rotation_prior_blur(x, ops, out=out, workspace=torch.empty(x.numel()))
    ref = motion._dense_blur(x, ops)
    _assert_same(got, ref, x)
    assert calls == [True, False, True]  # rows (0, 1), (2, 3): too wide a shared box, (5,)
    assert (got[4] == 0).all()


@pytest.mark.parametrize("grid_name", GRIDS)
def test_all_zero_distributions_stay_zero(grid_name):
    grid = GRIDS[grid_name]
    ops = rotation_blur_operators(grid, 5.0)
    out = torch.full((2, grid.size), float("nan"))
    got = rotation_prior_blur(torch.zeros(2, grid.size), ops, out=out)
    assert (got == 0).all()


def test_windowed_blur_is_deterministic():
    grid = GRIDS["5deg"]
    n_a, n_e, n_g = grid.shape
    ops = rotation_blur_operators(grid, 5.0)
    g = torch.Generator().manual_seed(5)
    x = torch.stack([_box(grid, (c, n_e // 2 + c % 5, 2 * c), (6, 6, 6), g) for c in range(0, 60, 7)])
    first = rotation_prior_blur(x, ops)
    assert torch.equal(first, rotation_prior_blur(x.clone(), ops))
