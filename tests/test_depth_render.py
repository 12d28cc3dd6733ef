"""The batched depth render (one instanced draw into an atlas of N RoI tiles) against today's per-particle
render (one ``Renderer.render(depth_only=True)`` per RoI): depth, validity mask, atlas chunking, the pyrender
path left intact, bad input, and the RGB-D filter's estimates with either renderer.

Measured here (llvmpipe, 400 RoIs of 64², random rotations, 0.6-1.0 m, boxes 0.7-1.3× the object's size):
default object: every common valid pixel within 0.27 mm, median 2 µm, ≤ 6 of 655k mask pixels differ;
YCB meshes (15.7k faces): 99.99 % within 0.04 mm; a handful of pixels (≤ 2 in 10⁵) differ by 1-3 mm, all on
depth edges (3×3 neighbourhood spanning ≥ 10 mm: silhouette / self-occlusion, where a pixel centre lies
within float rounding of a triangle edge), ≤ 4 mask pixels, all on the silhouette.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from rbpf.camera import Intrinsics
from rbpf.objects import ObjectModel, default_object
from rbpf.render import Renderer, view_poses

ASSETS = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb_models"
K = Intrinsics(1066.8, 1067.5, 313.0, 241.3, 640, 480)
EDGE_RANGE = 0.005  # a pixel whose 3×3 neighbourhood spans more depth than this (m) is on a depth edge


@pytest.fixture(scope="module")
def renderer():
    try:
        r = Renderer(64, 64)
    except RuntimeError as exc:
        pytest.skip(f"no headless OpenGL here: {exc}")
    yield r
    r.close()


def _rois(model: ObjectModel, n: int, size=(64, 64), seed: int = 0):
    """``n`` particle-like hypotheses: random rotations at 0.6-1.0 m, off-centre, each with a RoI box of
    0.7-1.3× the object's projected size, jittered (the object often crosses its RoI's edge)."""
    rng = np.random.default_rng(seed)
    square = Intrinsics(76.8, 76.8, 31.5, 31.5, 64, 64)
    T = view_poses(model, n, square, seed=seed + 1)
    T[:, 0, 3] += rng.normal(0, 0.02, n)
    T[:, 1, 3] += rng.normal(0, 0.02, n)
    T[:, 2, 3] = rng.uniform(0.6, 1.0, n)
    intrinsics = []
    for t in T[:, :3, 3]:
        u, v = K.fx * t[0] / t[2] + K.cx, K.fy * t[1] / t[2] + K.cy
        s = K.fx * model.diameter / t[2] * rng.uniform(0.7, 1.3)
        du, dv = rng.normal(0, 0.05 * s, 2)
        intrinsics.append(K.crop([u - s / 2 + du, v - s / 2 + dv, u + s / 2 + du, v + s / 2 + dv], *size))
    return T, intrinsics


def _per_particle(renderer, model, T, intrinsics) -> np.ndarray:
    return np.stack([renderer.render([(model, T[i])], Ki, depth_only=True).depth for i, Ki in enumerate(intrinsics)])


def _neighbourhood(depth: np.ndarray):
    """Per pixel: max and min (over > 0) of the 3×3 neighbourhood, and whether it touches background."""
    p = np.pad(depth, ((0, 0), (1, 1), (1, 1)))
    H, W = depth.shape[1:]
    stack = np.stack([p[:, i:i + H, j:j + W] for i in range(3) for j in range(3)])
    hi = stack.max(0)
    lo = np.where(stack > 0, stack, np.inf).min(0)
    return hi, lo, (stack == 0).any(0)


def _compare(ref: np.ndarray, new: np.ndarray) -> dict:
    """Agreement of a batched render with the per-particle reference (see the module docstring)."""
    a, b = ref > 0, new > 0
    both = a & b
    err = np.abs(ref - new)[both]
    hi, lo, touches_background = _neighbourhood(ref)
    edge = (hi - lo > EDGE_RANGE) | touches_background
    mask_diff = a != b
    return {"valid": int(a.sum()), "mask_diff": int(mask_diff.sum()),
            "mask_diff_off_silhouette": int((mask_diff & ~touches_background).sum()),
            "max_mm": 1e3 * float(err.max()), "median_mm": 1e3 * float(np.median(err)),
            "max_off_edge_mm": 1e3 * float(np.abs(ref - new)[both & ~edge].max()),
            "over_1mm": int((np.abs(ref - new)[both] > 1e-3).sum()),
            "over_1mm_off_edge": int(((np.abs(ref - new) > 1e-3) & both & ~edge).sum())}


def _assert_equivalent(c: dict, strict: bool) -> None:
    assert c["valid"] > 100, c
    assert c["mask_diff_off_silhouette"] == 0 and c["mask_diff"] <= max(3, 1e-4 * c["valid"]), c
    assert c["median_mm"] < 0.01 and c["max_off_edge_mm"] < 0.1 and c["over_1mm_off_edge"] == 0, c
    if strict:  # the default object: within 1 mm on every common valid pixel (measured max 0.27 mm)
        assert c["max_mm"] < 1.0, c
    else:  # scanned meshes: > 1 mm only on a few depth-edge pixels (measured ≤ 2e-5 of them)
        assert c["over_1mm"] <= max(2, 1e-4 * c["valid"]), c


def test_batched_depth_equals_per_particle_render_default_object(renderer):
    model = default_object()
    T, intrinsics = _rois(model, 150)
    c = _compare(_per_particle(renderer, model, T, intrinsics), renderer.render_depth_batch(model, T, intrinsics))
    print("default object, 150 RoIs:", c)
    _assert_equivalent(c, strict=True)


@pytest.mark.parametrize("name", ["011_banana", "035_power_drill"])
def test_batched_depth_equals_per_particle_render_ycb_mesh(renderer, name):
    path = ASSETS / name / "textured_simple_reoriented.obj"
    if not path.is_file():
        pytest.skip(f"{path} absent (the real meshes live in ../shared/assets beside the project)")
    model = ObjectModel.load(path, missing_texture="uniform")
    T, intrinsics = _rois(model, 100, seed=2)
    c = _compare(_per_particle(renderer, model, T, intrinsics), renderer.render_depth_batch(model, T, intrinsics))
    print(f"{name}, 100 RoIs:", c)
    _assert_equivalent(c, strict=False)


def test_non_square_tiles_and_atlas_chunks(renderer):
    model = default_object()
    T, intrinsics = _rois(model, 23, size=(48, 32), seed=5)
    ref = _per_particle(renderer, model, T, intrinsics)
    one = renderer.render_depth_batch(model, T, intrinsics)
    assert one.shape == (23, 32, 48) and one.dtype == np.float32
    _assert_equivalent(_compare(ref, one), strict=True)
    atlas, max_side = renderer._atlas, renderer._atlas.max_side
    atlas.max_side = 100  # 2 × 3 tiles per atlas: four draw calls
    try:
        chunked = renderer.render_depth_batch(model, T, intrinsics)
    finally:
        atlas.max_side = max_side
    _assert_equivalent(_compare(ref, chunked), strict=True)


def test_pyrender_path_unchanged_after_batched_render(renderer):
    model = default_object()
    T, intrinsics = _rois(model, 5, seed=7)
    before = renderer.render([(model, T[0])], intrinsics[0])
    renderer.render_depth_batch(model, T, intrinsics)
    after = renderer.render([(model, T[0])], intrinsics[0])
    assert np.array_equal(before.depth, after.depth) and np.array_equal(before.color, after.color)
    # one Intrinsics for all poses: every tile is that render (to the rounding of the tile's place)
    same = renderer.render_depth_batch(model, np.repeat(T[:1], 3, 0), intrinsics[0])
    for tile in same:
        _assert_equivalent(_compare(after.depth[None], tile[None]), strict=True)
    assert renderer.render_depth_batch(model, T[:0], intrinsics[0]).shape == (0, 64, 64)


def test_bad_input_is_reported_in_one_line(renderer):
    model = default_object()
    T, intrinsics = _rois(model, 2)
    with pytest.raises(ValueError, match=r"shape \(N, 4, 4\)"):
        renderer.render_depth_batch(model, T[:, :3], intrinsics)
    with pytest.raises(ValueError, match="one Intrinsics per pose"):
        renderer.render_depth_batch(model, T, intrinsics[:1])
    with pytest.raises(ValueError, match="one image size"):
        renderer.render_depth_batch(model, T, [intrinsics[0], K.crop([0, 0, 10, 10], 32)])
    bad = T.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        renderer.render_depth_batch(model, bad, intrinsics)
    r = Renderer(16, 16)
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.render_depth_batch(model, T, intrinsics)


def test_mesh_depth_renderer_batched_equals_loop(renderer):
    from rbpf.filter import MeshDepthRenderer

    model = default_object()
    T, intrinsics = _rois(model, 40, seed=3)
    R, t = torch.from_numpy(T[:, :3, :3]).float(), torch.from_numpy(T[:, :3, 3]).float()
    batched = MeshDepthRenderer(renderer, model)(R, t, intrinsics)
    loop = MeshDepthRenderer(renderer, model, batched=False)(R, t, intrinsics)
    assert batched.shape == loop.shape == (40, 64, 64) and batched.dtype == torch.float32
    _assert_equivalent(_compare(loop.numpy(), batched.numpy()), strict=True)
    with pytest.raises(ValueError, match="MeshDepthRenderer needs"):
        MeshDepthRenderer(renderer, model)(R, t[:3], intrinsics)


def test_rgbd_filter_estimates_match_with_either_renderer(renderer):
    """A short RGB-D run on a rendered depth frame of the default object: the batched render gives the
    per-particle render's estimates (same seed, same particles)."""
    from rbpf.autoencoder import AutoEncoder
    from rbpf.codebook import CanonicalView, Codebook
    from rbpf.filter import FilterConfig, MeshDepthRenderer, PoseRBPF
    from rbpf.frame import Frame
    from rbpf.rotations import EulerGrid

    model = default_object()
    cam = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 0.5)
    scene = renderer.render([(model, pose)], cam)
    frames = [Frame(scene.color, cam, scene.depth, im_id=i) for i in range(4)]
    torch.manual_seed(0)
    ae = AutoEncoder(32, (4, 8, 8, 8), 16).eval()
    grid = EulerGrid(30.0)
    codes = torch.nn.functional.normalize(torch.randn(grid.size, 16, generator=torch.Generator().manual_seed(1)), dim=1)
    view = CanonicalView(32, 72.0, 0.4)
    book = Codebook(codes, grid, view, "test", {"diameter": view.diameter(0.8)})
    cfg = FilterConfig(variant="rgbd", num_particles=30, init_hypotheses=30, depth_size=32, lost_threshold=-1.0)
    runs = []
    for batched in (False, True):
        f = PoseRBPF(cfg, ae, book, depth_renderer=MeshDepthRenderer(renderer, model, batched=batched))
        runs.append([f.step(fr, [50.0, 30.0, 110.0, 90.0] if i == 0 else None) for i, fr in enumerate(frames)])
    for old, new in zip(*runs):
        assert torch.allclose(old.t, new.t, atol=1e-4), (old.t, new.t)
        assert torch.allclose(old.R, new.R, atol=1e-3)
