"""Translation from a tight 2D box (issue: the diameter rule puts objects 15–30 % too far): the box of the
matched codebook view gives the depth; the initial depth range contains the true depth.

Renders the built-in object and the banana of ../shared at random rotations, depths and image positions
(640×480), takes the tight box of the rendered silhouette (edge to edge) and the grid bin nearest to the true
allocentric rotation (the bin a perfect encoder would match), and compares with the true translation.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from rbpf.camera import Intrinsics, box_from_translation, projected_boxes, translation_from_box
from rbpf.codebook import CanonicalView, Codebook, inplane_boxes, view_boxes
from rbpf.filter import box_translation
from rbpf.filter.sources import box_depth_range, matched_box_translation
from rbpf.objects import default_object, load_object
from rbpf.rotations import EulerGrid, egocentric_to_allocentric, quaternion_to_matrix

ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
BANANA = ASSETS / "ycb_models" / "011_banana" / "textured_simple_reoriented.obj"
K = Intrinsics(572.4, 573.6, 325.3, 242.0, 640, 480)
N = 60


def test_translation_from_box_inverts_the_reference_view_exactly():
    # the reference view seen again on the optical axis at z = 1 m under focal 500: every box coordinate
    # scales about the principal point by k = (500 / 144) · (0.5 / 1.0)
    Kt = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    ref = torch.tensor([10.0, 20.0, 50.0, 44.0], dtype=torch.float64)  # canonical 64² image, centre 31.5
    z0, f0, c0, k = 0.5, 144.0, 31.5, (500.0 / 144.0) * 0.5
    box = (ref - c0) * k + torch.tensor([320.0, 240.0, 320.0, 240.0], dtype=torch.float64)
    t = translation_from_box(box, Kt, ref, z0, f0, c0)
    torch.testing.assert_close(t, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    # and back: the box the object at t has (the inverse), here and off the axis
    torch.testing.assert_close(box_from_translation(t, Kt, ref, z0, f0, c0), box)
    t_off = torch.tensor([0.12, -0.05, 0.8], dtype=torch.float64)
    back = translation_from_box(box_from_translation(t_off, Kt, ref, z0, f0, c0), Kt, ref, z0, f0, c0)
    torch.testing.assert_close(back, t_off)


def _cases(obj, seed: int):
    """Random poses fully inside the image: (R_ego, t, tight box from the rendered silhouette)."""
    from rbpf.render import Renderer

    rng = np.random.default_rng(seed)
    renderer = Renderer(K.width, K.height)
    out = []
    while len(out) < N:
        R = quaternion_to_matrix(torch.from_numpy(rng.normal(size=4))).numpy()
        z = rng.uniform(0.4, 1.2)
        t = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.2, 0.2) * z, z])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        mask = renderer.render([(obj, T)], K, depth_only=True).depth > 0
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        if not len(rows) or rows[0] == 0 or cols[0] == 0 or rows[-1] == K.height - 1 or cols[-1] == K.width - 1:
            continue  # truncated by the image border: not a tight box of the whole object
        out.append((R, t, np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5])))
    return out


def _check(obj, seed: int):
    view = CanonicalView.for_object(obj, 64)
    grid = EulerGrid(5.0)  # the paper's grid
    book = Codebook(torch.zeros(grid.size, 1), grid, view, "boxes only", boxes=view_boxes(obj, grid, view))
    Kt = K.tensor(torch.float32)
    rel_new, rel_old, centre_err, inside = [], [], [], []
    for R, t, box in _cases(obj, seed):
        b = torch.as_tensor(box, dtype=torch.float32)
        R_allo = egocentric_to_allocentric(torch.as_tensor(R, dtype=torch.float32), torch.as_tensor(t, dtype=torch.float32))
        bin_, _ = grid.nearest(R_allo[None])
        est = matched_box_translation(b, Kt, book, bin_[0])
        old = box_translation(b, Kt, view, 0.8)
        rel_new.append(abs(float(est[2]) - t[2]) / t[2])
        rel_old.append(abs(float(old[2]) - t[2]) / t[2])
        centre_err.append(float(np.linalg.norm(est.numpy() - t)) / t[2])
        z_min, z_max = box_depth_range(b, Kt, book)
        inside.append(z_min <= t[2] <= z_max)
    out = {"median_rel_new": float(np.median(rel_new)), "median_rel_old": float(np.median(rel_old)),
           "median_t_err_rel": float(np.median(centre_err)), "inside": float(np.mean(inside))}
    print(f"\n{obj.name}: {out}")
    return out


@pytest.mark.parametrize("name", ["default", "banana"])
def test_box_depth_from_the_matched_view_is_within_3_percent(name):
    if name == "banana" and not BANANA.is_file():
        pytest.skip(f"shared test assets not found at {ASSETS} (the banana mesh)")
    obj = default_object() if name == "default" else load_object({"name": "011_banana", "path": str(BANANA)})
    r = _check(obj, seed=1 if name == "default" else 2)
    # measured (5° grid, 60 poses): default 1.0 % (diameter rule 13 %), banana 2.0 % (24 %); the floor is 3 %
    assert r["median_rel_new"] <= 0.03
    assert r["median_rel_old"] > r["median_rel_new"]
    assert r["inside"] >= 0.99


def test_projected_boxes_bound_the_projected_points():
    obj = default_object()
    R = quaternion_to_matrix(torch.randn(5, 4, generator=torch.Generator().manual_seed(0)).double())
    t = torch.tensor([0.05, -0.02, 0.6], dtype=torch.float64)
    Kt = K.tensor(torch.float64)
    pts = torch.as_tensor(obj.points, dtype=torch.float64)
    boxes = projected_boxes(torch.as_tensor(np.asarray(obj.mesh.convex_hull.vertices)), R, t, Kt)
    for r, b in zip(R, boxes):
        cam = pts @ r.T + t
        uv = torch.stack((Kt[0, 0] * cam[:, 0] / cam[:, 2] + Kt[0, 2], Kt[1, 1] * cam[:, 1] / cam[:, 2] + Kt[1, 2]), -1)
        assert bool((uv.amin(0) >= b[:2] - 1e-9).all() and (uv.amax(0) <= b[2:] + 1e-9).all())


def test_inplane_boxes_equal_the_boxes_of_every_grid_rotation():
    """Factoring the in-plane angle out of the grid's boxes changes nothing: the same boxes as projecting
    every rotation's points (15° grid, the built-in object's hull, off-centre principal point)."""
    obj = default_object()
    grid = EulerGrid(15.0)
    hull = torch.as_tensor(np.asarray(obj.mesh.convex_hull.vertices), dtype=torch.float64)
    focal, z0, c0 = 144.0, 0.45, 40.5
    Kt = torch.tensor([[focal, 0.0, c0], [0.0, focal, c0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    direct = projected_boxes(hull, grid.matrices(torch.float64), torch.tensor([0.0, 0.0, z0], dtype=torch.float64), Kt)
    torch.testing.assert_close(inplane_boxes(hull, grid, focal, z0, c0, dtype=torch.float64), direct, rtol=0, atol=1e-9)
    torch.testing.assert_close(inplane_boxes(hull, grid, focal, z0, c0, chunk=7), direct, rtol=0, atol=1e-4)
