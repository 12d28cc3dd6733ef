import numpy as np
import pytest
import torch

from rbpf.autoencoder import AutoEncoder
from rbpf.camera import Intrinsics
from rbpf.codebook import CanonicalView, Codebook
from rbpf.filter import (FilterConfig, MeshDepthRenderer, NoisyGroundTruthSource, PoseRBPF, box_translation,
                         systematic_resample)
from rbpf.frame import Frame, ObjectAnnotation
from rbpf.rotations import EulerGrid

K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
BOX = [50.0, 30.0, 110.0, 90.0]


def _parts(code_dim=16):
    torch.manual_seed(0)
    ae = AutoEncoder(32, (4, 8, 8, 8), code_dim).eval()
    grid = EulerGrid(30.0)
    codes = torch.nn.functional.normalize(torch.randn(grid.size, code_dim, generator=torch.Generator().manual_seed(1)), dim=1)
    view = CanonicalView(32, 72.0, 0.4)  # an object whose diameter fills 0.8 of the views' side
    return ae, Codebook(codes, grid, view, "test", {"diameter": view.diameter(0.8)})


def _frames(n=4, depth=False):
    rng = np.random.default_rng(0)
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 0.5)
    out = []
    for i in range(n):
        img = (rng.random((120, 160, 3)) * 255).astype(np.uint8)
        d = np.full((120, 160), 0.5, np.float32) if depth else None
        out.append(Frame(img, K, d, [ObjectAnnotation(1, pose)], im_id=i))
    return out


def _run(cfg, frames, **kw):
    ae, cb = _parts()
    f = PoseRBPF(cfg, ae, cb, **kw)
    return [f.step(fr, BOX) if i == 0 or cfg.variant == "gt_box" else f.step(fr) for i, fr in enumerate(frames)]


def test_same_seed_identical_outputs_and_other_seed_differs():
    frames = _frames()
    cfg = dict(num_particles=12, init_hypotheses=10, lost_threshold=-1.0)
    a = _run(FilterConfig(seed=3, **cfg), frames)
    b = _run(FilterConfig(seed=3, **cfg), frames)
    c = _run(FilterConfig(seed=4, **cfg), frames)
    for ea, eb in zip(a, b):
        assert torch.equal(ea.R, eb.R) and torch.equal(ea.t, eb.t)
        assert ea.diagnostics["ess"] == eb.diagnostics["ess"]
    assert not torch.equal(a[-1].t, c[-1].t)
    d = a[-1].diagnostics
    assert {"ess", "max_similarity", "entropy", "lost", "unique", "timings"} <= set(d)
    assert {"crop", "encode", "match", "likelihood", "blur", "resample", "estimate"} <= set(d["timings"])
    assert 1.0 <= d["ess"] <= 12.0 and np.isfinite(d["entropy"])
    assert torch.allclose(a[-1].R @ a[-1].R.T, torch.eye(3), atol=1e-4)


def test_initialisation_stays_on_the_box_ray_and_in_range():
    cfg = FilterConfig(num_particles=8, init_hypotheses=16, init_centre_jitter=0.0, init_depth="range",
                       init_z_range=(0.4, 0.9))
    est = _run(cfg, _frames(1))[0]
    assert est.diagnostics["initialized"]
    u = K.fx * est.t[0] / est.t[2] + K.cx
    v = K.fy * est.t[1] / est.t[2] + K.cy
    assert float(u) == pytest.approx(80.0, abs=1e-3) and float(v) == pytest.approx(60.0, abs=1e-3)
    assert 0.4 <= float(est.t[2]) <= 0.9


def test_initialisation_depths_come_from_the_box_not_the_fixed_range():
    _, cb = _parts()
    z_box = float(box_translation(torch.tensor(BOX), K.tensor(), cb.view, 0.8)[2])  # an upper bound
    cfg = FilterConfig(num_particles=8, init_hypotheses=16, init_z_range=(5.0, 6.0))  # init_depth="box"
    est = _run(cfg, _frames(1))[0]
    z_min, z_max = est.diagnostics["init_depth_range"]
    assert (z_min, z_max) == pytest.approx((z_box / 3, z_box * 1.05))  # no view boxes: [z/3, z (1 + margin)]
    assert z_min - 1e-6 <= float(est.t[2]) <= z_max + 1e-6  # the fixed range is not used
    with pytest.raises(ValueError, match="init_depth"):
        FilterConfig(init_depth="spread")


def test_gt_box_translation_comes_from_the_box():
    ests = _run(FilterConfig(variant="gt_box", num_particles=6, init_hypotheses=6, lost_threshold=-1.0), _frames(3))
    _, cb = _parts()
    expect = box_translation(torch.tensor(BOX), K.tensor(), cb.view, 0.8)
    assert torch.allclose(ests[-1].t, expect, atol=1e-5)


def test_gt_box_encodes_one_roi_for_all_particles_with_the_same_result(monkeypatch):
    """Every gt_box particle has the box's translation, so one RoI stands for all of them: the same weights,
    distributions and estimate as encoding N identical RoIs, from a one-crop encoder batch."""
    from rbpf.filter.variants import BoxTranslation

    cfg = FilterConfig(variant="gt_box", num_particles=6, init_hypotheses=6, lost_threshold=-1.0,
                       resample_every_frame=False)
    ae, cb = _parts()
    batches, codes = [], PoseRBPF._codes

    def counted(self, image, translations, K, t0):
        batches.append(len(translations))
        return codes(self, image, translations, K, t0)

    monkeypatch.setattr(PoseRBPF, "_codes", counted)

    def run():
        f = PoseRBPF(cfg, ae, cb)
        ests = [f.step(fr, BOX) for fr in _frames(3)]
        return ests, f.state.weights.clone(), f.state.distributions[: f.state.num_unique].clone()

    one, w1, d1 = run()
    shared = batches[-2:]  # the updates of frames 1 and 2 (frame 0 initialises from its hypotheses)
    monkeypatch.setattr(BoxTranslation, "shared_translation", False)
    batches.clear()
    many, wn, dn = run()
    assert shared == [1, 1] and batches[-2:] == [6, 6]
    assert torch.allclose(w1, wn) and torch.allclose(d1, dn, rtol=1e-5, atol=1e-12)
    for a, b in zip(one, many):
        assert torch.allclose(a.R, b.R, atol=1e-6) and torch.allclose(a.t, b.t)


def test_without_resampling_the_rotation_follows_the_weighty_particles_and_estimate_is_idempotent():
    """``resample_every_frame=False``: particles keep unequal weights, and the summary weighs each row by its
    particle (the paper's max-summary when they are equal); a second ``estimate()`` in a step returns the same
    estimate and leaves the constant-velocity memory (mean, previous mean) as it was."""
    cfg = FilterConfig(num_particles=6, init_hypotheses=6, lost_threshold=-1.0, resample_every_frame=False,
                       ess_threshold=0.0)
    ae, cb = _parts()
    f = PoseRBPF(cfg, ae, cb)
    frames = _frames(2)
    f.step(frames[0], BOX)
    est = f.step(frames[1])
    st = f.state
    assert st.num_unique == 6 and not bool((st.weights == st.weights[0]).all())
    expect = (st.unique * (6 * st.weights)[:, None]).amax(dim=0)
    assert torch.allclose(f.rotation_summary(), expect)
    mean, prev = st.mean.clone(), st.prev_mean.clone()
    again = f.estimate()
    assert again is est and torch.equal(st.mean, mean) and torch.equal(st.prev_mean, prev)
    f._drop_state()  # (a step that failed midway, Tracker.reset): no stale estimate from the cache
    with pytest.raises(RuntimeError, match="not initialised"):
        f.estimate()


def test_lost_flag_and_reinitialisation():
    ae, cb = _parts()
    f = PoseRBPF(FilterConfig(num_particles=6, init_hypotheses=6, lost_threshold=1.0), ae, cb)
    frames = _frames(3)
    assert f.step(frames[0], BOX).lost
    assert f.step(frames[1], BOX).diagnostics["initialized"]  # lost + a box → re-initialised
    assert not f.step(frames[2]).diagnostics["initialized"]  # lost, no box → keeps tracking


def test_box_check_flags_an_estimate_whose_box_disagrees_with_the_detector():
    """``box_check_iou``: a detector box far from the box the estimate projects to flags the frame lost and the
    next box re-starts the filter; the estimate's own projected box agrees (IoU 1) and flags nothing."""
    from rbpf.camera import box_from_translation

    ae, cb = _parts()
    boxes = torch.tensor([[7.5, 9.5, 23.5, 21.5]]).expand(cb.grid.size, 4).contiguous()  # every view's box
    cb = Codebook(cb.codes, cb.grid, cb.view, "test", cb.meta, boxes)
    frames = _frames(4)
    f = PoseRBPF(FilterConfig(num_particles=8, init_hypotheses=8, lost_threshold=-1.0, box_check_iou=0.5), ae, cb)
    f.step(frames[0], BOX)
    est = f.step(frames[1])  # no box: nothing to check
    assert not est.lost and "box_iou" not in est.diagnostics
    own = box_from_translation(est.t.float(), K.tensor(), boxes[0], cb.view.z0, cb.view.focal, (cb.view.size - 1) / 2)
    assert f.box_agreement(est, frames[1], own.tolist()) == pytest.approx(1.0, abs=1e-5)
    est = f.step(frames[2], [0.0, 0.0, 20.0, 20.0])  # a detection elsewhere in the image
    assert est.lost and est.diagnostics["lost"] and est.diagnostics["box_iou"] < 0.5
    assert f.step(frames[3], BOX).diagnostics["initialized"]
    with pytest.raises(ValueError, match="box_check_iou"):
        FilterConfig(box_check_iou=1.5)
    with pytest.warns(UserWarning, match="no view boxes"):  # an old codebook: said, not silently unchecked
        PoseRBPF(FilterConfig(num_particles=2, lost_threshold=-1.0, box_check_iou=0.5), *_parts())


def test_init_box_sigma_starts_at_the_depth_whose_box_matches_the_start_box():
    """``init_box_sigma``: hypotheses over a wide depth range are scored × the agreement of their projected box
    with the start box, so the filter starts where the two boxes coincide: every view's box is a 16 px square
    centred in the 32 px RoI at z0 = 0.4 m (focal 72), so the 60 px start box under focal 300 puts the object at
    z = 0.4 · (300 / 72) / (60 / 16) = 0.4444 m."""
    from rbpf.camera import box_from_translation, box_iou

    ae, cb = _parts()
    boxes = torch.tensor([[7.5, 7.5, 23.5, 23.5]]).expand(cb.grid.size, 4).contiguous()
    cb = Codebook(cb.codes, cb.grid, cb.view, "test", cb.meta, boxes)
    z_true = 0.4 * (300.0 / 72.0) / (60.0 / 16.0)
    for seed in range(3):
        cfg = FilterConfig(num_particles=8, init_hypotheses=16, lost_threshold=-1.0, init_depth="range",
                           init_z_range=(0.25, 1.0), init_box_sigma=0.02, seed=seed)
        est = PoseRBPF(cfg, ae, cb).step(_frames(1)[0], BOX)
        assert float(est.t[2]) == pytest.approx(z_true, rel=0.01)
        own = box_from_translation(est.t.float(), K.tensor(), boxes[0], cb.view.z0, cb.view.focal, 15.5)
        assert box_iou(own, BOX) > 0.97
    with pytest.raises(ValueError, match="init_box_sigma"):
        FilterConfig(init_box_sigma=0.0)


def test_box_sigma_multiplies_each_weight_by_its_box_agreement_in_frames_with_a_box():
    """``box_sigma``: with a detector box, each particle's weight is × ``φ(IoU(box_R(t), box))`` under its
    rotation posterior; every view's box is the same 16 px square here, so the factor is ``φ`` of the one box
    the particle projects to, whatever its posterior. Particles spread along the box's ray at known depths:
    the weights with the option equal those without × φ (renormalised), the largest at the depth whose box is
    the detector's (0.4444 m, see above); without a box in the frame nothing changes."""
    from rbpf.camera import box_from_translation, box_iou

    ae, cb = _parts()
    boxes = torch.tensor([[7.5, 7.5, 23.5, 23.5]]).expand(cb.grid.size, 4).contiguous()
    cb = Codebook(cb.codes, cb.grid, cb.view, "test", cb.meta, boxes)
    frames = _frames(2)
    z = torch.linspace(0.36, 0.56, 8)
    centre = torch.tensor([80.0, 60.0])  # BOX's centre
    t = torch.stack(((centre[0] - K.cx) / K.fx * z, (centre[1] - K.cy) / K.fy * z, z), dim=1)

    def weights(box_sigma, box):
        cfg = FilterConfig(num_particles=8, init_hypotheses=4, lost_threshold=-1.0, translation_sigma=(0, 0, 0),
                           box_sigma=box_sigma)
        f = PoseRBPF(cfg, ae, cb)
        f.step(frames[0], BOX)
        f.state.translations = t.clone()
        f.state.mean = f.state.prev_mean = t.mean(0)  # no velocity: predict() keeps the translations
        f.predict()
        f.update(frames[1], box)
        assert torch.allclose(f.state.translations, t)
        return f.state.weights.double()

    plain = weights(None, BOX)
    iou = torch.stack([torch.as_tensor(box_iou(box_from_translation(ti, K.tensor(), boxes[0], cb.view.z0,
                                                                     cb.view.focal, 15.5), BOX)) for ti in t])
    phi = torch.exp(-0.5 * ((1 - iou.double()) / 0.05) ** 2)
    expected = plain * phi / (plain * phi).sum()
    got = weights(0.05, BOX)
    assert torch.allclose(got, expected, rtol=1e-4, atol=1e-12)
    assert abs(float(t[int(got.argmax()), 2]) - 0.4 * (300.0 / 72.0) / (60.0 / 16.0)) < 0.015
    assert torch.allclose(weights(0.05, None), plain)  # no box in this frame: the codebook's weights alone
    far = weights(0.01, [0.0, 0.0, 8.0, 8.0])  # a box no particle overlaps, a tiny σ: the floor, not 0 / 0
    assert torch.isfinite(far).all() and torch.allclose(far, plain)
    with pytest.raises(ValueError, match="box_sigma"):
        FilterConfig(box_sigma=-1.0)
    with pytest.warns(UserWarning, match="no view boxes.*filter.box_sigma do nothing"):  # an old codebook
        PoseRBPF(FilterConfig(num_particles=2, lost_threshold=-1.0, box_sigma=0.1), *_parts())


def test_plusplus_and_resampling_every_frame_off():
    frames = _frames()
    src = NoisyGroundTruthSource(1, rotation_noise_deg=5.0, translation_noise=0.0, seed=0)
    cfg = FilterConfig(variant="plusplus", num_particles=10, init_hypotheses=8, plusplus_fraction=0.5,
                       plusplus_translation_sigma=(0.0, 0.0, 0.0), resample_every_frame=False, ess_threshold=0.0,
                       lost_threshold=-1.0)
    ae, cb = _parts()
    f = PoseRBPF(cfg, ae, cb, pose_source=src)
    f.step(frames[0], BOX)
    f.predict()
    f.update(frames[1])
    on_gt = (f.state.translations - torch.tensor([0.0, 0.0, 0.5])).norm(dim=1) < 1e-6
    assert int(on_gt.sum()) == 5
    assert abs(float(f.state.weights.sum()) - 1.0) < 1e-5
    assert not f.resample()  # ESS threshold 0: keep the weights
    assert f.state.num_unique == 10 and torch.equal(f.state.index, torch.arange(10))
    assert torch.allclose(f.state.unique.sum(1), torch.ones(10), rtol=1e-5)


def test_plusplus_particles_redrawn_without_resampling_start_at_equal_weight():
    """Without per-frame resampling the weights carry over, so a particle redrawn around the external pose must
    not inherit the (here vanishing) weight of the one it replaces: it would stay negligible wherever it lands."""
    frames = _frames()
    src = NoisyGroundTruthSource(1, rotation_noise_deg=5.0, translation_noise=0.0, seed=0)
    cfg = FilterConfig(variant="plusplus", num_particles=10, init_hypotheses=8, plusplus_fraction=0.5,
                       plusplus_translation_sigma=(0.0, 0.0, 0.0), resample_every_frame=False, ess_threshold=0.0,
                       lost_threshold=-1.0)
    f = PoseRBPF(cfg, *_parts(), pose_source=src)
    f.step(frames[0], BOX)
    f.predict()
    f.state.weights = torch.tensor([1.0] + [1e-30] * 9)  # one particle holds all the weight
    (model,) = f.models
    model.propose(f, frames[1], None, frames[1].intrinsics.tensor(torch.float32, f.device))
    on_gt = (f.state.translations - torch.tensor([0.0, 0.0, 0.5])).norm(dim=1) < 1e-6
    w = f.state.weights
    assert int(on_gt.sum()) == 5 and float(w.sum()) == pytest.approx(1.0)
    kept = 0.0 if on_gt[0] else 1.0  # particle 0's weight unless it was redrawn
    assert torch.allclose(w[on_gt], torch.full((5,), 0.1 / (kept + 0.5)))


def _rgbd_filter(boxes=False, **overrides):
    """A 6-particle rgbd filter on the default object's mesh, and its renderer (skips without offscreen GL);
    ``boxes``: give every view of the codebook one box (for the box likelihood)."""
    from rbpf.objects import default_object
    try:
        from rbpf.render import Renderer
        renderer = Renderer(16, 16)
    except RuntimeError as exc:
        pytest.skip(f"no offscreen OpenGL here: {exc}")
    ae, cb = _parts()
    if boxes:
        cb = Codebook(cb.codes, cb.grid, cb.view, "test", cb.meta,
                      torch.tensor([[7.5, 9.5, 23.5, 21.5]]).expand(cb.grid.size, 4).contiguous())
    cfg = FilterConfig(variant="rgbd", num_particles=6, init_hypotheses=6, depth_size=16, lost_threshold=-1.0,
                       **overrides)
    return PoseRBPF(cfg, ae, cb, depth_renderer=MeshDepthRenderer(renderer, default_object())), renderer


def test_rgbd_runs_with_the_mesh_renderer():
    f, renderer = _rgbd_filter()
    frames = _frames(2, depth=True)
    f.step(frames[0], BOX)
    est = f.step(frames[1])
    assert "depth_render" in est.diagnostics["timings"] and np.isfinite(est.diagnostics["ess"])
    renderer.close()


@pytest.mark.parametrize("scale, warned", [(1.0, None), (10.0, "too far"), (0.1, "too near")])
def test_a_depth_image_in_another_unit_is_named_at_the_first_box(caplog, scale, warned):
    """The depth in the start box (0.5 m, × ``scale``) against the depths the 60 px box allows the 14 cm object
    (0.24–0.75 m): 0.1 mm PNGs read as millimetres are 10× too far, and the 0.05–20 m plausibility check
    passes them (found 2026-12-25: tz 4.8 m for 0.53 m, no warning). Warned once, with the scale to set."""
    import logging

    f, renderer = _rgbd_filter()
    frames = _frames(2, depth=True)
    for fr in frames:
        fr.depth = fr.depth * scale
    with caplog.at_level(logging.WARNING, logger="rbpf.filter.variants"):
        f.step(frames[0], BOX)
        f.initialize(frames[1], BOX)  # checked once per filter
    unit = [r.getMessage() for r in caplog.records if "another unit" in r.getMessage()]
    renderer.close()
    if warned is None:
        assert unit == []
    else:
        assert len(unit) == 1 and warned in unit[0] and "data.depth_scale" in unit[0] and "image 0" in unit[0]

def test_depth_stages_are_timed_apart_from_the_box_likelihood(monkeypatch):
    """A depth render that takes 1000 s on a fake clock is booked to ``depth_render`` alone, at initialisation
    (two rounds of hypotheses) and in an update: the stages after it start their own clock (the box likelihood,
    and at initialisation the likelihood and the crop, used to start from before the depth stages)."""
    import rbpf.filter.rbpf as rbpf_module

    f, renderer = _rgbd_filter(boxes=True, box_sigma=0.2)
    clock = [0.0]
    monkeypatch.setattr(rbpf_module.time, "perf_counter", lambda: clock[0])
    depth = f.models[0].renderer

    def slow_render(*args):
        clock[0] += 1000.0
        return depth(*args)

    monkeypatch.setattr(f.models[0], "renderer", slow_render)
    frames = _frames(2, depth=True)
    start = f.step(frames[0], BOX).diagnostics  # initialisation: the hypotheses, then the re-placed pair
    assert start["initialized"] and start["timings"]["depth_render"] == 2000.0
    assert sum(start["timings"].values()) == 2000.0  # booked once, to no other stage
    timings = f.step(frames[1], BOX).diagnostics["timings"]
    assert timings["depth_render"] == 1000.0 and sum(timings.values()) == 1000.0
    assert f._box_likelihood and timings["box_likelihood"] == 0.0 and timings["depth_likelihood"] == 0.0
    renderer.close()


def test_depth_check_flags_an_estimate_in_front_of_the_measured_surface_but_not_behind_an_occluder():
    """``depth_check``: the particles' weighted share of rendered pixels in front of the measured depth by more
    than τ. The default object (diameter ~0.1 m) at 0.3 m before a wall measured at 0.5 m: every rendered pixel is
    in front of it (share 1), so in a frame with a detector box the estimate is lost with the check, and not
    without it or without a box (the filter re-starts from a box). At 0.5 m behind an occluder measured at 0.2 m:
    nothing is in front (share 0), so occlusion never trips it."""
    from rbpf.objects import default_object
    try:
        from rbpf.render import Renderer
        renderer = Renderer(16, 16)
    except RuntimeError as exc:
        pytest.skip(f"no offscreen OpenGL here: {exc}")
    ae, cb = _parts()
    centre = torch.tensor([80.0, 60.0])  # BOX's centre

    def step(depth_check, z, wall, box=BOX):
        cfg = FilterConfig(variant="rgbd", num_particles=6, init_hypotheses=6, depth_size=16, lost_threshold=-1.0,
                           translation_sigma=(0, 0, 0), depth_check=depth_check)
        f = PoseRBPF(cfg, ae, cb, depth_renderer=MeshDepthRenderer(renderer, default_object()))
        first, frame = _frames(2, depth=True)
        f.step(first, BOX)
        t = torch.tensor([(centre[0] - K.cx) / K.fx * z, (centre[1] - K.cy) / K.fy * z, z]).expand(6, 3).clone()
        f.state.translations = t
        f.state.mean = f.state.prev_mean = t[0]  # no velocity: predict() keeps the translations
        frame.depth = np.full_like(frame.depth, wall)
        return f.step(frame, box)

    try:
        near = step(0.5, 0.3, 0.5)
        # ~1: the few rendered pixels whose RoI reaches past the image edge have no measurement (measured 0.986)
        assert near.diagnostics["depth_violation"] == pytest.approx(1.0, abs=0.05) and near.lost
        assert not step(None, 0.3, 0.5).lost and "depth_violation" not in step(None, 0.3, 0.5).diagnostics
        hidden = step(0.5, 0.3, 0.5, box=None)  # no box (the detector sees nothing): measured, not acted on
        assert hidden.diagnostics["depth_violation"] == pytest.approx(1.0, abs=0.05) and not hidden.lost
        occluded = step(0.5, 0.5, 0.2)
        assert occluded.diagnostics["depth_violation"] == 0.0 and not occluded.lost
        rgb = PoseRBPF(FilterConfig(num_particles=6, init_hypotheses=6, lost_threshold=-1.0, depth_check=0.5), ae, cb)
        f0, f1 = _frames(2)
        rgb.step(f0, BOX)
        assert "depth_violation" not in rgb.step(f1, BOX).diagnostics  # nothing measures depth: no check
    finally:
        renderer.close()
    with pytest.raises(ValueError, match="depth_check"):
        FilterConfig(depth_check=1.0)


def test_redetection_flags_a_filter_held_at_a_wrong_depth_but_not_one_at_the_box_s_best_hypothesis():
    """``redetect_every``: the box's hypotheses are scored again beside the estimate's translation,
    ``gain = log(max_h score_h / score_est)``. Planted scene: the codebook holds the code of the RoI at 0.5 m on the
    box ray, where every hypothesis lies (z range [0.5, 0.5], no jitter). A filter there scores as they do: gain 0
    (the same crop), not lost. Held at 0.3 m on the same ray (its box fits as well: the RoI only grows), its crop
    matches no code: gain ≫ ``redetect_gain``, lost with the re-detection, not without it, not before the
    ``redetect_every``-th frame with a box and not in a frame without one. Measuring changes neither the state nor
    the filter's random stream."""
    from rbpf.camera import roi_boxes
    from rbpf.codebook import encode_images
    from rbpf.filter.observation import crop_rois, image_tensor

    class PixelEncoder(torch.nn.Module):  # a fixed random projection of the centred crop: tells crops apart
        input_size = 32                   # (a random conv net's codes share one direction: cosine 0.99999)

        def __init__(self):
            super().__init__()
            self.register_buffer("W", torch.randn(3 * 32 * 32, 16, generator=torch.Generator().manual_seed(2)))

        def encode(self, x):
            return (x - x.mean(dim=(1, 2, 3), keepdim=True)).flatten(1) @ self.W

    _, cb = _parts()
    ae = PixelEncoder()
    yy, xx = np.meshgrid(np.linspace(0, 1, 120), np.linspace(0, 1, 160), indexing="ij")
    img = (np.stack([np.sin(6 * xx) ** 2, np.cos(5 * yy) ** 2, xx * yy], -1) * 255).astype(np.uint8)
    frame = Frame(img, K, None, [], im_id=0)
    ray = box_translation(torch.tensor(BOX), K.tensor(), cb.view, 1.0)
    ray = ray / ray[2]
    roi = roi_boxes(0.5 * ray[None], K.tensor(), cb.view.z0, cb.view.size, cb.view.focal)
    cb.codes[7] = torch.nn.functional.normalize(encode_images(ae, crop_rois(image_tensor(img), roi, cb.view.size),
                                                              autocast=False)[0], dim=0)

    def filt(z, **kw):
        cfg = FilterConfig(num_particles=6, init_hypotheses=8, init_depth="range", init_z_range=(0.5, 0.5),
                           init_centre_jitter=0.0, translation_sigma=(0.0, 0.0, 0.0), alpha=0.0, lost_threshold=-1.0,
                           bf16_encoder=False, **kw)
        f = PoseRBPF(cfg, ae, cb)
        f.step(frame, BOX)
        t = (z * ray).expand(6, 3).clone()
        f.state.translations, f.state.mean, f.state.prev_mean = t, t[0].clone(), t[0].clone()
        return f

    right = filt(0.5, redetect_every=1).step(frame, BOX)
    assert right.diagnostics["redetect_gain"] == pytest.approx(0.0, abs=1e-3) and not right.lost
    assert "redetect" in right.diagnostics["timings"]
    wrong = filt(0.3, redetect_every=1)
    before = (wrong.state.translations.clone(), wrong.state.weights.clone(), wrong.generator.get_state())
    est = wrong.step(frame, BOX)
    # by hand: cosines of both crops' codes to the codebook, φ = exp(−(s − 1)² / 2σ²) (the top is the planted 1),
    # floored at e^−64; the gain is the log ratio of their sums
    phi = []
    for z in (0.5, 0.3):
        box = roi_boxes(z * ray[None], K.tensor(), cb.view.z0, cb.view.size, cb.view.focal)
        code = torch.nn.functional.normalize(ae.encode(crop_rois(image_tensor(img), box, cb.view.size)), dim=1)
        s = (code @ cb.codes.T)[0].double().numpy()
        phi.append(np.maximum(np.exp(-((s - 1.0) / 0.05) ** 2 / 2), np.exp(-64.0)).sum())
    assert est.diagnostics["redetect_gain"] == pytest.approx(np.log(phi[0] / phi[1]), rel=1e-3)
    assert est.diagnostics["redetect_gain"] > FilterConfig().redetect_gain and est.lost and wrong.lost
    plain = filt(0.3)  # without re-detection: the same step, nothing measured, not lost
    plain_est = plain.step(frame, BOX)
    assert "redetect_gain" not in plain_est.diagnostics and not plain_est.lost
    assert torch.equal(plain_est.t, est.t) and torch.equal(plain.generator.get_state(), wrong.generator.get_state())
    state = wrong.state
    gain = wrong.redetection_gain(est, frame, BOX)  # a measure only: the state stays as it was
    assert gain == pytest.approx(est.diagnostics["redetect_gain"], rel=1e-6)
    assert torch.equal(state.translations, before[0]) and torch.equal(state.weights, before[1])
    second = filt(0.3, redetect_every=2)
    assert "redetect_gain" not in second.step(frame).diagnostics  # no box: no check, and not counted
    first = second.step(frame, BOX)
    assert "redetect_gain" not in first.diagnostics and not first.lost  # the first frame with a box of two
    assert second.step(frame, BOX).lost
    # its hypotheses' stream is its own: neither this filter's main stream nor that of the next seed
    seeds = [PoseRBPF(FilterConfig(num_particles=6, seed=s, bf16_encoder=False), ae, cb) for s in (0, 1)]
    draws = [g.get_state() for g in (seeds[0]._redetect_generator, seeds[0].generator, seeds[1].generator)]
    assert not torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])
    for bad in ({"redetect_every": 0}, {"redetect_every": 1.5}, {"redetect_gain": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            FilterConfig(**bad)


def test_config_errors_are_clear():
    with pytest.raises(ValueError, match="unknown keys"):
        FilterConfig.from_dict({"num_particle": 3})
    with pytest.raises(ValueError, match="variant"):
        FilterConfig(variant="rgbx")
    ae, cb = _parts()
    with pytest.raises(ValueError, match="depth_renderer"):
        PoseRBPF(FilterConfig(variant="rgbd"), ae, cb)
    # no box to start from: nothing to report yet (a detector miss on the first frames of a video)
    assert PoseRBPF(FilterConfig(num_particles=2, lost_threshold=0.5), ae, cb).step(_frames(1)[0]) is None
    assert systematic_resample(torch.ones(3)).tolist() == [0, 1, 2]


def _planted(bf16: bool, fused: bool = True):
    """A still scene with particles that do not move; the codebook entry of one bin is the (fp32) code of
    the particles' own RoI, so the posterior peaks there. Returns the filter and its estimates."""
    from rbpf.camera import roi_boxes
    from rbpf.codebook import encode_images
    from rbpf.filter.observation import crop_rois, image_tensor
    ae, cb = _parts()
    yy, xx = np.meshgrid(np.linspace(0, 1, 120), np.linspace(0, 1, 160), indexing="ij")
    img = (np.stack([np.sin(6 * xx) ** 2, np.cos(5 * yy) ** 2, xx * yy], -1) * 255).astype(np.uint8)
    frame = Frame(img, K, None, [], im_id=0)
    cfg = FilterConfig(num_particles=8, init_hypotheses=4, init_z_range=(0.5, 0.5), init_centre_jitter=0.0,
                       translation_sigma=(0.0, 0.0, 0.0), alpha=0.0, lost_threshold=-1.0, bf16_encoder=bf16,
                       match_dtype="bfloat16" if bf16 else "float32", fused_encoder=fused)
    t = box_translation(torch.tensor(BOX), K.tensor(), cb.view, 1.0)  # any point on the box ray works
    t = t * (0.5 / t[2])
    box = roi_boxes(t[None], K.tensor(), cb.view.z0, cb.view.size, cb.view.focal)
    code = encode_images(ae, crop_rois(image_tensor(img), box, cb.view.size), autocast=False)[0]
    planted = 7
    cb.codes[planted] = torch.nn.functional.normalize(code, dim=0)
    f = PoseRBPF(cfg, ae, cb)
    ests = [f.step(frame, BOX)] + [f.step(frame) for _ in range(2)]
    return f, ests, planted


def test_bf16_paths_match_fp32_on_a_fixed_case():
    from rbpf.filter.estimate import rotation_summary
    from rbpf.rotations import geodesic_angle
    threads = torch.get_num_threads()
    f32, e32, planted = _planted(bf16=False)
    f16, e16, _ = _planted(bf16=True)
    assert torch.get_num_threads() == threads  # the estimate's single-thread section restores the count
    assert int(rotation_summary(f32.state.unique).argmax()) == planted
    assert int(rotation_summary(f16.state.unique).argmax()) == planted
    assert e32[-1].diagnostics["max_similarity"] == pytest.approx(1.0, abs=1e-4)
    assert e16[-1].diagnostics["max_similarity"] == pytest.approx(1.0, abs=2e-2)
    assert float(geodesic_angle(e16[-1].R, e32[-1].R)) < np.radians(1.0)
    assert torch.allclose(e16[-1].t, e32[-1].t, atol=1e-6)


def test_fused_encoder_path_equals_the_plain_encoder_in_fp32():
    _, fused, _ = _planted(bf16=False, fused=True)
    _, plain, _ = _planted(bf16=False, fused=False)
    for a, b in zip(fused, plain):
        assert torch.allclose(a.R, b.R, atol=1e-5) and torch.allclose(a.t, b.t, atol=1e-6)
        assert a.diagnostics["max_similarity"] == pytest.approx(b.diagnostics["max_similarity"], abs=1e-5)


@pytest.mark.parametrize("match_dtype", ["bfloat16", "float32"])
def test_two_state_sized_buffers_and_no_estimate_mid_step(match_dtype):
    """The filter holds two (N + 1, M) buffers and a workspace smaller than the two; from predict() to
    resample() the distributions' buffer is spent (the blur's intermediate, then the posterior), so
    estimate() and predict() refuse; after resample() every live distribution is normalised again."""
    frames = _frames(5)
    cfg = FilterConfig(num_particles=12, init_hypotheses=10, lost_threshold=-1.0, match_dtype=match_dtype)
    ae, cb = _parts()
    f = PoseRBPF(cfg, ae, cb)
    f.step(frames[0], BOX)

    def buffers():
        found = {id(v): v for v in vars(f).values() if isinstance(v, torch.Tensor) and v.numel() >= cb.grid.size
                 and (v.ndim == 1 or v.shape[-1] == cb.grid.size)}  # not the grid's quaternions, matrices
        found[id(f.state.distributions)] = f.state.distributions
        return found

    for fr in frames[1:3]:
        f.predict()
        for spent in (f.estimate, f.predict):
            with pytest.raises(RuntimeError, match="call update"):
                spent()
        f.update(fr)
        with pytest.raises(RuntimeError, match="resample"):
            f.estimate()
        f.resample()
        state_sized = [b for b in buffers().values() if b.shape == (13, cb.grid.size)]
        assert len(state_sized) == 2 and len(buffers()) == 3
        assert sum(b.numel() for b in buffers().values()) <= 3 * 13 * cb.grid.size
        sums = f.state.unique.sum(1)
        assert torch.allclose(sums, torch.ones_like(sums), rtol=1e-5)
        f.estimate()


@pytest.mark.parametrize("match_dtype", ["bfloat16", "float32"])
def test_a_small_workspace_and_encoder_batch_give_the_same_track(monkeypatch, match_dtype):
    """The bfloat16 matmul a slice of bins at a time, the priors gathered a few particles at a time and the
    RoIs encoded a few at a time give the estimates of one-pass computation (the same values per bin)."""
    import rbpf.filter.rbpf as module
    import rbpf.precision as precision

    frames = _frames(6)
    ae, cb = _parts()
    # the bf16 matmul's slices run on any CPU here (emulated where bf16 is not native: slow, but a tiny grid)
    monkeypatch.setattr(precision, "native_bf16", lambda device="cpu": True)

    def track(chunk, batch):
        monkeypatch.setattr(module, "_CHUNK_ELEMENTS", chunk)
        cfg = FilterConfig(num_particles=12, init_hypotheses=10, lost_threshold=-1.0, match_dtype=match_dtype,
                           encoder_batch=batch, bf16_encoder=False)
        f = PoseRBPF(cfg, ae, cb)
        assert f.match_dtype == getattr(torch, match_dtype)
        out = [f.step(fr, BOX if i == 0 else None) for i, fr in enumerate(frames)]
        return out, f

    whole, f_whole = track(1 << 30, 64)
    parts, f_parts = track(3 * cb.grid.size + 7, 5)  # 3 particles or ~6 / 12 bins' slices at a time
    assert f_parts._work.numel() < 13 * cb.grid.size <= f_whole._work.numel()
    for a, b in zip(whole, parts):
        assert torch.allclose(a.R, b.R, atol=1e-5) and torch.allclose(a.t, b.t, atol=1e-6)
        assert a.diagnostics["max_similarity"] == pytest.approx(b.diagnostics["max_similarity"], abs=1e-5)
    assert torch.allclose(f_whole.state.unique, f_parts.state.unique, rtol=1e-4, atol=1e-9)


def test_a_re_initialisation_that_fails_midway_leaves_no_corrupted_state():
    """initialize() scores its hypotheses in the state's buffers: when it fails over a running state (here the
    rgbd depth render, after the similarities were written), that state is dropped (no stale rows read as
    distributions), and the next box starts afresh."""
    f, renderer = _rgbd_filter()
    frames = _frames(3, depth=True)
    f.step(frames[0], BOX)
    f.step(frames[1])
    depth = f.models[0].renderer

    def broken(*args, **kwargs):
        raise RuntimeError("the GL context went away")

    f.models[0].renderer = broken
    with pytest.raises(RuntimeError, match="GL context"):
        f.initialize(frames[2], BOX)
    assert f.state is None and f.lost
    f.models[0].renderer = depth
    est = f.step(frames[2], BOX)
    assert est.diagnostics["initialized"]
    sums = f.state.unique.sum(1)
    assert torch.allclose(sums, torch.ones_like(sums), rtol=1e-5)
    renderer.close()


def test_an_update_that_fails_midway_drops_the_state_and_the_next_box_restarts():
    """rgbd on a frame without depth fails inside update(), after the distributions' buffer was spent: the
    filter forgets its particles (no stale "call resample()" later) and the next box re-initialises it."""
    f, renderer = _rgbd_filter()
    with_depth, without = _frames(3, depth=True), _frames(1)
    f.step(with_depth[0], BOX)
    with pytest.raises(ValueError):
        f.step(without[0])
    assert f.state is None and f.step(with_depth[1]) is None  # no box: nothing to report, no stale error
    est = f.step(with_depth[1], BOX)
    assert est.diagnostics["initialized"] and f.step(with_depth[2]) is not None
    renderer.close()


def test_rgbd_refuses_a_first_frame_without_depth():
    """Not a pose from the RGB alone on the first frame and the error only on the second: the first one already
    says what is missing."""
    f, renderer = _rgbd_filter()
    with pytest.raises(ValueError, match=r"filter variant 'rgbd' needs frames with depth \(Frame.depth\), image 0 "
                                         r"has none"):
        f.step(_frames(1)[0], BOX)
    assert f.state is None and f.step(_frames(1, depth=True)[0], BOX).diagnostics["initialized"]
    renderer.close()
