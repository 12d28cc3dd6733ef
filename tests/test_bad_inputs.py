"""Bad inputs and faults (issue 13): each case asserts a one-line error naming the field or file, or the
documented recovery; none may give a traceback from deep inside, a silent wrong result or a NaN pose.
Meshes have their own suite (test_bad_input_meshes.py); kills are in test_kills.py."""

import json
import logging
import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from rbpf.autoencoder import AutoEncoder, load_autoencoder, save_autoencoder
from rbpf.camera import Intrinsics, check_box
from rbpf.codebook import CanonicalView, Codebook
from rbpf.filter import FilterConfig, PoseRBPF
from rbpf.filter.single_frame import SingleFrameEstimator
from rbpf.frame import Frame, ObjectAnnotation
from rbpf.io import CorruptFileError
from rbpf.rotations import EulerGrid
from rbpf.tracking import StandInBoxes

REPO = Path(__file__).resolve().parents[1]
K = Intrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)
BOX = [50.0, 30.0, 110.0, 90.0]
IMAGE = np.full((120, 160, 3), 90, np.uint8)


def _one_line(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text, f"multi-line error: {text!r}"
    return text


def _parts():
    torch.manual_seed(0)
    ae = AutoEncoder(32, (4, 8, 8, 8), 16).eval()
    grid = EulerGrid(30.0)
    codes = torch.nn.functional.normalize(torch.randn(grid.size, 16, generator=torch.Generator().manual_seed(1)), dim=1)
    view = CanonicalView(32, 72.0, 0.4)  # an object whose diameter fills 0.8 of the views' side
    return ae, Codebook(codes, grid, view, "test", {"lost_threshold": 0.5, "diameter": view.diameter(0.8)})


# -- images, intrinsics, depth ---------------------------------------------------------------------------
@pytest.mark.parametrize("image, match", [
    (IMAGE.astype(np.float32), "uint8 RGB in 0..255, got float32"),
    (IMAGE.astype(np.float64) / 255.0, "uint8 RGB in 0..255, got float64"),
    (IMAGE.astype(np.uint16) * 257, "uint8 RGB in 0..255, got uint16"),
    (IMAGE[..., 0], r"\(H, W, 3\) RGB"),
    (np.concatenate([IMAGE, IMAGE[..., :1]], 2), r"\(H, W, 3\) RGB"),
    (IMAGE[:60, :80], "80x60 but intrinsics are for 160x120"),
])
def test_wrong_images_are_refused(image, match):
    with pytest.raises(ValueError, match=match) as e:
        Frame(image, K)
    _one_line(e)


@pytest.mark.parametrize("kwargs, match", [
    (dict(fx=float("inf")), "Intrinsics.fx must be finite and > 0"),
    (dict(fx=0.0), "Intrinsics.fx must be finite and > 0"),
    (dict(fy=-300.0), "Intrinsics.fy must be finite and > 0"),
    (dict(cx=float("nan")), "Intrinsics.cx must be finite"),
    (dict(width=0), "Intrinsics.width must be a positive integer"),
])
def test_wrong_intrinsics_are_refused(kwargs, match):
    values = dict(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120) | kwargs
    with pytest.raises(ValueError, match=match) as e:
        Intrinsics(**values)
    _one_line(e)


@pytest.mark.parametrize("cx, cy", [(400.0, 59.5), (79.5, -30.0), (1e6, 1e6)])
def test_principal_point_outside_the_image_is_refused(cx, cy):
    with pytest.raises(ValueError, match="principal point .* outside the 160x120 image") as e:
        Frame(IMAGE, Intrinsics(300.0, 300.0, cx, cy, 160, 120))
    _one_line(e)


def test_intrinsics_of_an_image_twice_the_size_warn_once(caplog):
    # cam_K of a 320x240 camera (principal point at 159.5, 119.5) with its image halved: the point lands in
    # the image's corner
    K2 = Intrinsics(600.0, 600.0, 159.5, 119.5, 160, 120)
    with caplog.at_level(logging.WARNING, logger="rbpf.frame"):
        Frame(IMAGE, K2)
        Frame(IMAGE, K2)
    assert sum("far from the centre of the 160x120 image" in r.message for r in caplog.records) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, -0.3, 0.0])
def test_invalid_depth_readings_become_missing(bad):
    depth = np.full((120, 160), 0.5, np.float32)
    depth[10:20, 10:20] = bad
    frame = Frame(IMAGE, K, depth)
    assert np.isfinite(frame.depth).all() and (frame.depth >= 0).all()
    assert (frame.depth[10:20, 10:20] == 0).all() and (frame.depth[30:, 30:] == 0.5).all()


@pytest.mark.parametrize("depth, match", [
    (np.full((120, 160), 500, np.uint16), "float metres, got uint16"),
    (np.full((60, 80), 0.5, np.float32), r"Frame.depth must be \(120, 160\)"),
])
def test_wrong_depth_is_refused(depth, match):
    with pytest.raises(ValueError, match=match) as e:
        Frame(IMAGE, K, depth)
    _one_line(e)


def _rgbd(depth_value, n_frames=3):
    """An rgbd filter over frames of constant depth, with a stand-in depth renderer (a flat object at t_z)."""
    ae, cb = _parts()
    def render(R, t, intrinsics):  # noqa: ARG001 - the object as a fronto-parallel plate at its depth
        return t[:, 2, None, None].expand(len(intrinsics), 16, 16).clone()
    cfg = FilterConfig(variant="rgbd", num_particles=6, init_hypotheses=6, depth_size=16, lost_threshold=-1.0)
    f = PoseRBPF(cfg, ae, cb, depth_renderer=render)
    out = []
    for i in range(n_frames):
        depth = np.full((120, 160), depth_value, np.float32)
        depth[0, 0] = np.nan  # one NaN pixel: crashed rgbd with "resampling weights must be finite"
        out.append(f.step(Frame(IMAGE, K, depth, im_id=i), BOX if i == 0 else None))
    return out


def test_one_nan_depth_pixel_keeps_rgbd_finite():
    for est in _rgbd(0.5):
        assert torch.isfinite(est.t).all() and torch.isfinite(est.R).all()
        assert np.isfinite(est.diagnostics["ess"])


@pytest.mark.parametrize("value, message", [(0.0, "no valid depth in the object's region"),
                                             (500.0, "is the depth in millimetres")])
def test_missing_or_millimetre_depth_warns_once_per_run(caplog, value, message):
    with caplog.at_level(logging.WARNING, logger="rbpf.filter.variants"):
        ests = _rgbd(value)
    assert all(torch.isfinite(e.t).all() for e in ests)
    assert sum(message in r.message for r in caplog.records) == 1


# -- boxes -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("box, match", [
    ([50, 30, 50, 30], "at least 1 px wide and high"),
    ([60, 30, 50, 90], "at least 1 px wide and high"),
    ([50, 30, 110, np.nan], "4 finite numbers"),
    ([50, 30, 110], "4 finite numbers"),
    ([500, 400, 600, 500], "outside the 160x120 image"),
    ([-90, -90, -10, -10], "outside the 160x120 image"),
])
def test_bad_boxes_are_refused_by_check_box_and_both_trackers(box, match):
    with pytest.raises(ValueError, match=match) as e:
        check_box(box, 160, 120)
    _one_line(e)
    ae, cb = _parts()
    frame = Frame(IMAGE, K)
    with pytest.raises(ValueError, match=match):
        PoseRBPF(FilterConfig(num_particles=4, init_hypotheses=4), ae, cb).step(frame, box)
    with pytest.raises(ValueError, match=match):  # a zero-area box gave t = ±inf here
        SingleFrameEstimator(ae, cb).step(frame, box)


def test_a_one_pixel_annotated_box_counts_as_undetected():
    pose = np.eye(4)
    pose[2, 3] = 0.5
    frame = Frame(IMAGE, K)
    tiny = ObjectAnnotation(1, pose, np.array([70.0, 50.0, 71.0, 51.0]), 1.0)  # BOP w = h = 0: t_z was 83 m
    assert StandInBoxes()(frame, tiny) is None
    ok = ObjectAnnotation(1, pose, np.array([70.0, 50.0, 90.0, 70.0]), 1.0)
    assert StandInBoxes()(frame, ok) is not None


@pytest.mark.parametrize("kwargs, match", [(dict(min_visib_fract=1.5), "min_visib_fract must be"),
                                           (dict(min_visib_fract=-0.1), "min_visib_fract must be"),
                                           (dict(centre_noise=-0.1), "must be >= 0")])
def test_bad_box_source_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match) as e:
        StandInBoxes(**kwargs)
    _one_line(e)


# -- filter settings -------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    (dict(lost_threshold=1.5), "lost_threshold must be null"),
    (dict(lost_threshold=-2.0), "lost_threshold must be null"),
    (dict(blur_truncate=-1.0), "blur_truncate must be > 0"),
    (dict(blur_truncate=0.0), "blur_truncate must be > 0"),
    (dict(depth_margin=0.0), "depth_margin and depth_tau must be > 0"),
    (dict(depth_tau=-0.05), "depth_margin and depth_tau must be > 0"),
    (dict(init_centre_jitter=-0.1), "init_centre_jitter must be >= 0"),
    (dict(num_particles=0), "num_particles must be >= 1"),
    (dict(similarity_sigma=0.0), "similarity_sigma and depth_sigma must be > 0"),
    (dict(box_fill=1.5), r"box_fill must be null \(the codebook's view fill\) or in \(0, 1\]"),
    (dict(plusplus_fraction=2.0), r"plusplus_fraction must be in \[0, 1\]"),
    (dict(variant="rgbx"), "variant must be one of"),
])
def test_bad_filter_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match) as e:
        FilterConfig(**kwargs)
    assert _one_line(e).startswith("filter config: ")


def _no_gpu(monkeypatch, count: int = 0) -> None:
    """torch sees ``count`` CUDA GPUs here (0: none), whatever the machine has: the refusals run on GPU hosts too."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)


def test_a_gpu_index_past_the_machine_s_gpus_is_refused_naming_the_count(monkeypatch):
    from rbpf.precision import usable_device

    _no_gpu(monkeypatch, count=1)
    assert usable_device("cuda:0", "filter.device") == torch.device("cuda:0")
    with pytest.raises(ValueError, match=r"filter.device=cuda:1 but torch sees 1 CUDA GPU\(s\) on this machine") as e:
        usable_device("cuda:1", "filter.device")
    _one_line(e)
    assert usable_device("cuda:3", "filter.device", here=False) == torch.device("cuda:3")  # checked elsewhere


def test_cuda_on_a_machine_without_a_gpu_is_refused_naming_the_field(tmp_path, monkeypatch):
    from trainers.train import train

    _no_gpu(monkeypatch)  # also on a GPU host, where this test used to be skipped

    from conftest import compose
    from trainers.codebook import codebook_task
    from trainers.evaluate import EvaluateError, _validate
    from trainers.track import TrackError, validate

    cuda = r"filter.device=cuda but torch sees 0 CUDA GPU\(s\) on this machine .*use filter.device=cpu"
    for variant in ("rgb", "single_frame"):
        with pytest.raises(TrackError, match=cuda) as e:
            validate(_track_cfg("device=cuda", f"filter={variant}"))
        _one_line(e)
    with pytest.raises(EvaluateError, match=cuda):
        _validate(compose("evaluate", ["device=cuda", "action=track"]))
    _validate(compose("evaluate", ["device=cuda", "action=collect"]))  # a GPU run's files, collected on a CPU node
    FilterConfig(device="cuda")  # a config may be checked where it does not run
    with pytest.raises(ValueError, match="codebook.device=cuda:1 but torch sees 0 CUDA GPU") as e:
        train(_train_cfg(tmp_path, "codebook.device=cuda:1"), tmp_path / "run")
    _one_line(e)
    assert not (tmp_path / "run").exists()  # refused before any training
    with pytest.raises(ValueError, match="codebook.device=cuda but torch sees 0 CUDA GPU"):
        codebook_task(compose("codebook", ["preset=smoke", f"paths.outputs={tmp_path}", "codebook.device=cuda"]),
                      tmp_path / "codebook")
    from rbpf.api import Tracker

    with pytest.raises(ValueError, match="device=cuda but torch sees 0 CUDA GPU") as e:  # before any model loads
        Tracker.load(tmp_path / "no-models", device="cuda")
    _one_line(e)


def test_a_misspelt_device_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="filter.device='gpu' is not a device; expected cpu, cuda") as e:
        FilterConfig(device="gpu")
    _one_line(e)


def test_box_fill_defaults_to_the_codebook_views_and_another_is_refused():
    from dataclasses import replace
    from types import SimpleNamespace

    from rbpf.api import build_tracker

    ae, book = _parts()  # CanonicalView(32, 72.0, 0.4): fill = 72 d / (0.4 · 32); meta diameter at fill 0.8
    assert PoseRBPF(FilterConfig(num_particles=4), ae, book).box_fill == pytest.approx(0.8)  # from the codebook
    with pytest.raises(ValueError, match=r"box_fill=0.7 but the codebook's views fill 0.8 of their side .*unset "
                                         r"\(null\) or set it to 0.8") as e:
        PoseRBPF(FilterConfig(num_particles=4, box_fill=0.7), ae, book)
    _one_line(e)
    # a codebook built before it kept the diameter: the library alone cannot tell its fill, and says what to do
    old = replace(book, meta={})
    with pytest.raises(ValueError, match=r"predates its stored object diameter.*rbpf.api.load_models") as e:
        PoseRBPF(FilterConfig(num_particles=4), ae, old)
    _one_line(e)
    # the API knows the object: unset, the share its diameter fills in the codebook's views
    other = SimpleNamespace(name="obj", diameter=0.7 * 0.4 * 32 / 72.0)  # trained at view.fill 0.7
    assert build_tracker({"variant": "rgb", "num_particles": 4}, ae, old, other).box_fill == pytest.approx(0.7)
    assert build_tracker({"variant": "single_frame", "box_fill": None}, ae, old, other).fill == pytest.approx(0.7)
    for variant in ("rgb", "single_frame"):
        with pytest.raises(ValueError, match=r"filter.box_fill=0.8 but the codebook's views fill 0.7 of their side "
                                             r"with obj's diameter .*unset \(null\) or set it to 0.7") as e:
            build_tracker({"variant": variant, "box_fill": 0.8}, ae, old, other)
        _one_line(e)
    assert isinstance(build_tracker({"variant": "single_frame", "box_fill": 0.7}, ae, old, other),
                      SingleFrameEstimator)


# -- tracking and evaluation settings (before any model is loaded) ---------------------------------------
def _track_cfg(*overrides):
    from conftest import compose

    return compose("track", ["preset=smoke", *overrides])


def test_the_dataset_object_follows_the_trained_object_and_a_mismatch_is_refused():
    from trainers.track import TrackError, validate

    cfg = _track_cfg("object=bop", "object.obj_id=5", "data=ycbv")
    assert cfg.data.obj_id == 5  # follows object.obj_id: the encoder of object 5 tracks object 5
    validate(cfg)
    assert _track_cfg("data=ycbv").data.obj_id == 1  # a mesh of ../shared: the config's own id
    with pytest.raises(TrackError, match=r"data.obj_id=3 but object.obj_id=5: the encoder of object 5 would track "
                                         r"object 3; set data.obj_id=5") as e:
        validate(_track_cfg("object=bop", "object.obj_id=5", "data=ycbv", "data.obj_id=3"))
    _one_line(e)
    validate(_track_cfg("object=bop", "object.obj_id=5", "data=ycbv", "data.obj_id=3", "track.obj_id=3"))  # asked for


@pytest.mark.parametrize("override, match", [
    ("output.overlay_fps=0", "output.overlay_fps must be a number > 0, got 0"),
    ("output.overlay_every=0", r"output.overlay_every must be >= 1 \(every n-th frame\), got 0"),
    ("evaluation.baseline_sigma_deg=0", r"evaluation.baseline_sigma_deg must be > 0 \(degrees\)"),
    ("evaluation.vsd_tau=-0.02", r"evaluation.vsd_tau must be > 0 \(metres\), got -0.02"),
    ("evaluation.distribution_frame=-1", "evaluation.distribution_frame must be null"),
    ("track.max_frames=0", "track.max_frames must be null or >= 1, got 0"),
    ("boxes=first", r"boxes=first needs boxes.first=\[x0,y0,x1,y1\]"),
    ("boxes=first boxes.first=[100,50,40,30]", r"corners \[x0,y0,x1,y1\] with x1 > x0 .*not x, y, width, height"),
    ("boxes=first boxes.first=[a,50,140,130]", r"boxes.first must be 4 numbers \[x0,y0,x1,y1\] \(pixels\), got \['a'"),
    ("output.overlay_every=inf", "output.overlay_every must be >= 1"),
])
def test_bad_tracking_settings_fail_before_any_work(tmp_path, override, match):
    from trainers.track import TrackError, track

    with pytest.raises(TrackError, match=match) as e:
        track(_track_cfg(*override.split()), tmp_path / "run")  # before the models are looked for
    _one_line(e)
    assert not any((tmp_path / "run").iterdir())


def test_vsd_settings_of_an_evaluation_are_checked_when_vsd_is_on():
    from conftest import compose
    from trainers.evaluate import EvaluateError, _validate

    with pytest.raises(EvaluateError, match=r"evaluation.vsd_delta must be > 0 \(metres\), got 0") as e:
        _validate(compose("evaluate", ["dataset.name=tless", "evaluation.vsd_delta=0"]))
    _one_line(e)
    _validate(compose("evaluate", ["dataset.name=ycbv", "evaluation.vsd_delta=0"]))  # auto: VSD off, not read


def test_vsd_without_depth_is_refused_before_tracking():
    from trainers.evaluate import EvaluateError, _validate
    from trainers.track import TrackError, validate

    with pytest.raises(TrackError, match="evaluation.vsd=true needs depth images: set data.load_depth=true") as e:
        validate(_track_cfg("data=ycbv", "data.load_depth=false", "evaluation.vsd=true"))
    _one_line(e)
    validate(_track_cfg("data=ycbv", "evaluation.vsd=true"))
    from conftest import compose

    with pytest.raises(EvaluateError, match="evaluation.vsd=auto needs depth images: set dataset.load_depth=true") as e:
        _validate(compose("evaluate", ["dataset.name=tless", "dataset.load_depth=false"]))
    _one_line(e)
    _validate(compose("evaluate", ["dataset.name=ycbv", "dataset.load_depth=false"]))  # auto: VSD off on YCB-V


@pytest.mark.parametrize("override, example", [("dataset.scene_ids=48", "[48]"), ("dataset.obj_ids=5", "[5]"),
                                               ("dataset.obj_ids=[a]", "[1,5]"), ("dataset.scene_ids=[a]", "[48,49]")])
def test_ids_that_are_not_a_list_are_refused_naming_the_field(override, example):
    from conftest import compose
    from trainers.evaluate import EvaluateError, _validate

    key = override.split("=")[0]
    with pytest.raises(EvaluateError, match=rf"{key} must be null or a list of ids, e\.g\. {key}={re.escape(example)}, got") as e:
        _validate(compose("evaluate", [override]))
    _one_line(e)
    _validate(compose("evaluate", ["dataset.scene_ids=[000048]"]))  # BOP's folder name: the id 48, as split_jobs reads it


def test_the_demo_checks_its_tracking_settings_before_training(tmp_path, capsys):
    from trainers.demo import main

    assert main(["--preset", "smoke", "--variants", "rgb", "rbg", "--out", str(tmp_path / "demo"),
                 "--train", f"paths.outputs={tmp_path}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("demo: ") and "rbg" in err[-1], err
    assert not (tmp_path / "models").exists()  # nothing was trained


def test_unknown_filter_key_is_refused_by_name():
    with pytest.raises(ValueError, match="num_particle") as e:
        FilterConfig.from_dict({"num_particle": 3})
    _one_line(e)


# -- datasets (through Hydra's instantiate, as trainers.track builds them) ---------------------------------
def _bop_error(tmp_path, breakage) -> str:
    from hydra.utils import instantiate

    from test_bop import write_scene
    from trainers.jobs import one_line

    scene = write_scene(tmp_path)
    breakage(scene)
    with pytest.raises(Exception) as e:
        seq = instantiate({"_target_": "datamodules.bop.BopSequence", "root": str(tmp_path), "split": "test",
                           "scene_id": 3, "obj_id": 1})
        seq[0]
    line = one_line(e.value)
    assert "\n" not in line
    return line


def _rewrite(path: Path, edit) -> None:
    table = json.loads(path.read_text())
    edit(table)
    path.write_text(json.dumps(table))


@pytest.mark.parametrize("breakage, expected", [
    (lambda s: (s / "scene_gt.json").unlink(), "scene_gt.json"),
    (lambda s: (s / "scene_gt.json").write_text('{"0": [{"obj_id": 1'), "is not valid JSON"),
    (lambda s: (s / "scene_camera.json").unlink(), "scene_camera.json"),
    (lambda s: (s / "rgb" / "000000.png").unlink(), "000000"),
    (lambda s: _rewrite(s / "scene_gt_info.json", lambda t: t["0"][0].update(bbox_obj=[12, 20, -5, 15])),
     "negative size but visib_fract is 0.8"),
    (lambda s: _rewrite(s / "scene_gt_info.json", lambda t: t["0"][0].update(visib_fract=1.5)),
     "visib_fract must be in [0, 1]"),
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t["0"][0].pop("cam_t_m2c")), "no field 'cam_t_m2c'"),
    (lambda s: _rewrite(s / "scene_camera.json", lambda t: t["0"].update(cam_K=[5000.0, 0, 4000, 0, 5000, 3000, 0, 0, 1])),
     "principal point"),
    # the realistic slips: metres instead of millimetres, a non-rotation, keys and entries of another shape,
    # numbers as one string, a depth image of another size
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t["0"][0].update(cam_t_m2c=[0.01, 0.02, 0.5])),
     "mm in front of the camera; expected millimetres (BOP)"),
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t["0"][0].update(cam_R_m2c=[0] * 9)),
     "cam_R_m2c is not a rotation matrix"),
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t.update({"img_1": []})), "key 'img_1' is not an image id"),
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t.update({"0": t["0"][0]})), "image 0 must hold a JSON list"),
    (lambda s: _rewrite(s / "scene_gt.json", lambda t: t["0"].__setitem__(0, [1, 2])), "instance 0 must be a JSON object"),
    (lambda s: _rewrite(s / "scene_camera.json", lambda t: t["0"].update(cam_K=" ".join(map(str, t["0"]["cam_K"])))),
     "field 'cam_K' must be numbers"),
    (lambda s: iio.imwrite(s / "depth" / "000000.png", iio.imread(s / "depth" / "000000.png")[::2, ::2]),
     "image 0: Frame.depth must be"),
    (lambda s: _rewrite(s / "scene_camera.json", lambda t: t["0"].update(depth_scale=0)),
     "image 0 depth_scale must be > 0"),
    # a partly extracted archive: a truncated image; an image of another kind
    (lambda s: (s / "rgb" / "000000.png").write_bytes((s / "rgb" / "000000.png").read_bytes()[:40]),
     "000000.png: cannot read this image"),
    (lambda s: iio.imwrite(s / "depth" / "000000.png", np.zeros((120, 160, 3), np.uint8)),
     "000000.png: expected a one-channel depth image, got uint8 of shape (120, 160, 3)"),
])
def test_bop_errors_show_their_cause_in_one_line(tmp_path, breakage, expected):
    line = _bop_error(tmp_path, breakage)
    assert expected in line, line
    if line.startswith("Error in call to target"):
        assert "datamodules.bop.BopSequence" in line


def test_missing_dataset_root_names_it(tmp_path):
    from hydra.utils import instantiate

    from trainers.jobs import one_line

    with pytest.raises(Exception) as e:
        instantiate({"_target_": "datamodules.bop.BopSequence", "root": str(tmp_path / "nope"), "split": "test",
                     "scene_id": 1})
    line = one_line(e.value)
    assert "Error in call to target 'datamodules.bop.BopSequence'" in line and str(tmp_path / "nope") in line


# -- models ----------------------------------------------------------------------------------------------
def test_truncated_encoder_and_codebook_are_named(tmp_path):
    ae, cb = _parts()
    enc, book = save_autoencoder(ae, tmp_path / "encoder.pt"), cb.save(tmp_path / "codebook.pt")
    for path in (enc, book):
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError, match="encoder.pt is not a readable auto-encoder checkpoint") as e:
        load_autoencoder(enc)
    _one_line(e)
    with pytest.raises(CorruptFileError, match="codebook.pt is not a readable codebook file") as e:
        Codebook.load(book)
    _one_line(e)


def test_a_file_of_another_kind_is_named(tmp_path):
    path = tmp_path / "codebook.pt"
    torch.save({"weights": 1}, path)
    with pytest.raises(ValueError, match="is not a codebook file"):
        Codebook.load(path)
    with pytest.raises(ValueError, match="neither a save_autoencoder file nor"):
        load_autoencoder(path)
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(CorruptFileError, match="text.pt"):
        load_autoencoder(tmp_path / "text.pt")


def test_weights_of_another_architecture_are_named(tmp_path):
    ae, _ = _parts()
    path = save_autoencoder(ae, tmp_path / "encoder.pt")
    blob = torch.load(path, weights_only=False)
    blob["hparams"]["code_dim"] = 32
    torch.save(blob, path)
    with pytest.raises(ValueError, match="weights do not fit the saved architecture") as e:
        load_autoencoder(path)
    _one_line(e)


def test_atomic_writes_leave_the_old_file_when_the_writer_fails(tmp_path):
    from rbpf.io import atomic_path, write_json

    path = write_json(tmp_path / "metrics.json", {"add_auc": 1.0})
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text('{"add_au')
            raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"add_auc": 1.0} and list(tmp_path.iterdir()) == [path]


# -- training --------------------------------------------------------------------------------------------
def _train_cfg(tmp_path, *overrides):
    from conftest import compose

    return compose("train", ["preset=smoke", f"paths.outputs={tmp_path}", *overrides])


@pytest.mark.parametrize("override, match", [("codebook.grid_step_deg=7", "7"),
                                              ("codebook.eval_n=0", "codebook.eval_n must be >= 1"),
                                              ("trainer.max_steps=0", "trainer.max_steps must be >= 1"),
                                              ("data.batch_size=0", "data.batch_size must be >= 1, got 0"),
                                              ("data.num_workers=-1", "data.num_workers must be >= 0"),
                                              ("data.val_batches=0", r"data.val_batches must be >= 1 \(the held-out"),
                                              ("optim.lr=0", "optim.lr must be a finite number > 0, got 0"),
                                              ("optim.lr=abc", "optim.lr must be a finite number > 0, got 'abc'"),
                                              ("optim.warmup_steps=-5", "optim.warmup_steps must be >= 0"),
                                              ("codebook.batch_size=0", "codebook.batch_size must be >= 1"),
                                              ("view.fill=0", r"view.fill must be in \(0, 1\]"),
                                              ("view.fill=80", r"view.fill must be in \(0, 1\].*got 80"),
                                              ("codebook.device=gpu", "codebook.device='gpu' is not a device"),
                                              # found 2026-12-25 (a ZeroDivisionError, a failed float() or int(),
                                              # a negative tensor size after Lightning loaded, a NaN encoder)
                                              ("codebook.grid_step_deg=0", "codebook.grid_step_deg must be a number"),
                                              ("codebook.grid_step_deg=nan", "codebook.grid_step_deg must be a number"),
                                              ("seed=abc", "seed must be an integer, got 'abc'"),
                                              ("model.code_dim=-4", "model.code_dim must be >= 1, got -4"),
                                              ("data.pool_size=0", "data.pool_size must be null or >= 1"),
                                              ("data.pool_refresh=-1", "data.pool_refresh must be null or >= 0"),
                                              ("data.augment.shift_px=-3", "data.augment.shift_px must be a finite"),
                                              ("trainer.val_check_interval=0", "trainer.val_check_interval must be >= 1"),
                                              ("loss.code_weight=nan", "loss.code_weight must be a finite number >= 0"),
                                              ("loss.code_temperature=0", "loss.code_temperature must be a finite")])
def test_bad_training_settings_fail_before_any_work(tmp_path, override, match):
    from trainers.train import train

    with pytest.raises(ValueError, match=match) as e:
        train(_train_cfg(tmp_path, override), tmp_path / "run")
    _one_line(e)
    assert not (tmp_path / "run").exists() and not (tmp_path / "models").exists()  # nothing was trained


def test_a_ckpt_path_that_is_not_this_networks_training_checkpoint_is_refused(tmp_path):
    from trainers.jobs import build_object
    from trainers.train import _checkpoint_step, build_module, train

    cfg = _train_cfg(tmp_path)
    module = build_module(cfg, build_object(cfg.object))
    good = tmp_path / "last.ckpt"
    torch.save({"state_dict": module.state_dict(), "global_step": 5}, good)
    assert _checkpoint_step(good, module) == 5
    exported = tmp_path / "encoder.pt"
    torch.save({"weights": 1}, exported)
    with pytest.raises(ValueError, match=r"encoder.pt is not a training checkpoint \(no state_dict\)") as e:
        train(_train_cfg(tmp_path, f"ckpt_path={exported}"), tmp_path / "run")  # refused before fitting
    _one_line(e)
    other = {k: torch.zeros(v.shape[0] + 1, *v.shape[1:]) if v.ndim else v for k, v in module.state_dict().items()}
    wider = tmp_path / "wider.ckpt"
    torch.save({"state_dict": other, "global_step": 5}, wider)
    with pytest.raises(ValueError, match=r"wider.ckpt holds another network \(.* is \(\d+.*this model's") as e:
        _checkpoint_step(wider, module)
    _one_line(e)


def test_a_second_training_into_the_same_models_folder_is_refused(tmp_path):
    from trainers.train import models_lock

    with models_lock(tmp_path / "models"):
        with pytest.raises(RuntimeError, match="is being trained into by pid") as e:
            with models_lock(tmp_path / "models"):
                pass
        _one_line(e)
    with models_lock(tmp_path / "models"):  # released: usable again
        pass


def test_a_truncated_last_checkpoint_falls_back_to_the_previous_one(tmp_path, caplog):
    from trainers.train import _resume_checkpoint

    ckpt = tmp_path / "checkpoints"
    ckpt.mkdir()
    torch.save({"resume_key": "k", "global_step": 3}, ckpt / "step=3.ckpt")
    (ckpt / "last.ckpt").write_bytes(b"PK\x03\x04 truncated")
    with caplog.at_level(logging.WARNING, logger="trainers.train"):
        assert _resume_checkpoint(ckpt, "k") == (ckpt / "step=3.ckpt", 3)
    assert any("last.ckpt is unreadable" in r.message for r in caplog.records)
    assert _resume_checkpoint(ckpt, "other") is None  # another configuration: start fresh


def test_a_checkpoint_in_torch_s_older_format_is_read_not_taken_for_unreadable(tmp_path):
    """The resume check maps a checkpoint's tensors (``mmap``), which torch does only for its zip format: a file
    in the older format is read whole instead, not skipped as unreadable (and then overwritten by a fresh run)."""
    from rbpf.io import load_torch
    from trainers.train import _resume_checkpoint

    ckpt = tmp_path / "checkpoints"
    ckpt.mkdir()
    torch.save({"resume_key": "k", "global_step": 7, "w": torch.ones(3)}, ckpt / "last.ckpt",
               _use_new_zipfile_serialization=False)
    assert not (ckpt / "last.ckpt").read_bytes().startswith(b"PK")
    assert torch.equal(load_torch(ckpt / "last.ckpt", "checkpoint", mmap=True)["w"], torch.ones(3))
    assert _resume_checkpoint(ckpt, "k") == (ckpt / "last.ckpt", 7)


def test_another_configurations_checkpoints_are_parked_not_overwritten(tmp_path, caplog):
    from trainers.train import _resume_checkpoint

    ckpt = tmp_path / "checkpoints"  # job 0 of sweep A was killed at step 40; job 0 of sweep B reuses its folder
    ckpt.mkdir()
    torch.save({"resume_key": "a" * 64, "global_step": 40}, ckpt / "last.ckpt")
    with caplog.at_level(logging.WARNING, logger="trainers.train"):
        assert _resume_checkpoint(ckpt, "b" * 64) is None  # B starts fresh ...
    assert "belongs to another configuration; kept in" in caplog.text
    assert not (ckpt / "last.ckpt").exists() and (ckpt / "other" / ("a" * 16) / "last.ckpt").is_file()  # ... A kept
    torch.save({"resume_key": "b" * 64, "global_step": 7}, ckpt / "last.ckpt")  # B is killed at step 7
    assert _resume_checkpoint(ckpt, "a" * 64) == (ckpt / "last.ckpt", 40)  # sweep A again: from its step 40
    assert (ckpt / "other" / ("b" * 16) / "last.ckpt").is_file() and not (ckpt / "other" / ("a" * 16)).exists()
    assert _resume_checkpoint(ckpt, "b" * 64) == (ckpt / "last.ckpt", 7)  # and B from its step 7


@pytest.mark.parametrize("tool, override, expected", [
    ("train", "codebook.grid_step_deg=7", "train: ValueError: "),
    ("codebook", "action=make", "codebook: ValueError: action must be one of"),  # under run_task since 2026-12-24
])
def test_entry_point_errors_are_one_line_on_the_command_line(tmp_path, tool, override, expected):
    proc = subprocess.run([sys.executable, "-m", f"trainers.{tool}", "preset=smoke", f"paths.outputs={tmp_path}",
                           override], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(expected) and override.split("=")[1] in last, last


def test_renderer_left_open_at_exit_prints_nothing():
    code = "from rbpf.render import Renderer\nr = Renderer(32, 32)\nclass A: pass\na = A(); a.r = r; a.me = a\n"
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    if "cannot create an offscreen OpenGL context" in proc.stderr:
        pytest.skip("no offscreen OpenGL here")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_json_safe_writes_strict_json_from_numpy_and_non_finite_values():
    """No ``NaN`` / ``Infinity`` tokens (invalid JSON for most readers) and no numpy scalars in written metrics."""
    import json

    from rbpf.io import json_safe

    value = {"auc": np.float32(61.5), "n": np.int64(3), "err": float("nan"), "curve": (1.0, float("inf")),
             "nested": [{"x": torch.tensor(2.0)}]}
    safe = json_safe(value)
    assert safe == {"auc": 61.5, "n": 3, "err": None, "curve": [1.0, None], "nested": [{"x": 2.0}]}
    assert type(safe["n"]) is int and json.loads(json.dumps(safe, allow_nan=False)) == safe


# -- detections files ------------------------------------------------------------------------------------
@pytest.mark.parametrize("header, row, match", [
    ("im_id,x0,y0,x1,y1,score", "0,50,30,110,90,nan", r"line 3: score 'nan' must be a finite number"),
    ("im_id,x0,y0,x1,y1,score", "0,50,30,110,90,inf", r"line 3: score 'inf' must be a finite number"),
    ("im_id,x0,y0,x1,y1,score", "0,50,30,110,90,high", r"line 3: score 'high' must be a finite number"),
    ("im_id,x0,y0,x1,y1,score", "0,nan,30,110,90,0.5", r"line 3: x0 'nan' must be a finite number"),
    ("im_id,x0,y0,x1,y1,score", "0,50,30,110,-inf,0.5", r"line 3: y1 '-inf' must be a finite number"),
    ("scene_id,im_id,obj_id,x0,y0,x1,y1,score", "3,0,1,50,30,110,90,nan", r"line 3: score 'nan' must be a finite"),
    ("scene_id,im_id,obj_id,x0,y0,x1,y1,score", "3,0,1,50,30,NaN,90,0.5", r"line 3: x1 'NaN' must be a finite"),
])
def test_a_non_finite_score_or_box_in_a_detections_csv_names_its_line_and_field(tmp_path, header, row, match):
    """A NaN score dropped the row silently (the tracker started from a worse box, or from none)."""
    from datamodules.detections import read_best_detections

    good = "0,40,20,100,80,0.3" if header.startswith("im_id") else "3,0,1,40,20,100,80,0.3"
    path = tmp_path / "dets.csv"
    path.write_text(f"{header}\n{good}\n{row}\n")
    with pytest.raises(ValueError, match=rf"dets\.csv: {match}") as e:
        read_best_detections(path, "csv", 3, 1)
    _one_line(e)


@pytest.mark.parametrize("edit, match", [
    (dict(score=float("nan")), "entry 1: score nan must be a finite number"),
    (dict(score=float("inf")), "entry 1: score inf must be a finite number"),
    (dict(score="0.9x"), "entry 1: score '0.9x' must be a finite number"),
    (dict(bbox=[50, float("nan"), 60, 60]), "entry 1: bbox y nan must be a finite number"),
    (dict(bbox=[50, 30, "wide", 60]), "entry 1: bbox w 'wide' must be a finite number"),
])
def test_a_non_finite_score_or_box_in_bop_detections_names_its_entry_and_field(tmp_path, edit, match):
    from datamodules.detections import read_bop_detections, read_bop_detections_all

    good = {"scene_id": 3, "image_id": 0, "category_id": 1, "bbox": [40, 20, 60, 60], "score": 0.3}
    path = tmp_path / "dets.json"
    path.write_text(json.dumps([good, good | {"bbox": [50, 30, 60, 60], "score": 0.9} | edit]))  # NaN / Infinity tokens
    for read in (read_bop_detections, read_bop_detections_all):
        with pytest.raises(ValueError, match=rf"dets\.json: {re.escape(match)}") as e:
            read(path, 3, 1)
        _one_line(e)


def test_an_rgb_image_of_another_size_in_a_bop_scene_is_named_when_read(tmp_path):
    """One image of another size got intrinsics for its own size: a far-off-centre warning and a wrong pose."""
    from datamodules.bop import BopSequence
    from test_bop import write_scene

    scene = write_scene(tmp_path)  # images 0 and 5, 80x60
    iio.imwrite(scene / "rgb" / "000005.png", np.full((120, 160, 3), 100, np.uint8))
    seq = BopSequence(tmp_path, "test", 3, obj_id=1, load_depth=False)  # no image read up front
    with pytest.raises(ValueError, match=r"rgb/000005\.png is 160x120 but the scene's images are 80x60 "
                                         r"\(as rgb/000000\.png\)") as e:
        seq[1]  # before frame 0 was read: its size from the file
    _one_line(e)
    assert seq[0].image.shape == (60, 80, 3)
    with pytest.raises(ValueError, match=r"rgb/000005\.png is 160x120"):
        seq[1]


# -- filter settings: alpha's range, non-finite values, the variants, the API's box (review of FilterConfig) -----
INF, NAN = float("inf"), float("nan")


@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha=3.0), r"alpha must be in \[0, 1\]"),
    (dict(alpha=5), r"alpha must be in \[0, 1\].*got 5"),
    (dict(alpha=-0.5), r"alpha must be in \[0, 1\]"),
    (dict(alpha=NAN), r"alpha must be in \[0, 1\].*got nan"),
    (dict(alpha="0.5"), r"alpha must be in \[0, 1\].*got '0.5'"),
    (dict(similarity_sigma=INF), "similarity_sigma and depth_sigma must be > 0 and finite"),
    (dict(depth_sigma=INF), "similarity_sigma and depth_sigma must be > 0 and finite"),
    (dict(translation_sigma=[INF, 0, 0]), r"translation_sigma must be 3 finite stds >= 0 \(m\), got \[inf, 0.0, 0.0\]"),
    (dict(translation_sigma=[0.01, NAN, 0.02]), "translation_sigma must be 3 finite stds >= 0"),
    (dict(translation_sigma=0.01), "translation_sigma must be 3 finite stds >= 0"),
    (dict(plusplus_translation_sigma=(0.0, 0.0, INF)), "plusplus_translation_sigma must be 3 finite stds >= 0"),
    (dict(rotation_sigma_deg=INF), "rotation_sigma_deg must be >= 0 and finite"),
    (dict(blur_truncate=INF), "blur_truncate must be > 0 and finite"),
    (dict(neighbourhood_deg=INF), "neighbourhood_deg must be > 0 and finite"),
    (dict(init_z_range=(0.3, INF)), r"init_z_range must be \[z_min, z_max\] with 0 < z_min <= z_max < inf"),
    (dict(depth_margin=INF), "depth_margin and depth_tau must be > 0 and finite"),
    (dict(depth_tau=INF), "depth_margin and depth_tau must be > 0 and finite"),
    (dict(init_centre_jitter=INF), "init_centre_jitter must be >= 0 and finite"),
    (dict(redetect_gain=INF), "redetect_gain must be > 0 and finite"),
    (dict(init_box_sigma=INF), r"init_box_sigma must be null \(codebook score alone\) or a finite number > 0"),
    (dict(box_sigma=INF), r"box_sigma must be null \(no box likelihood\) or a finite number > 0"),
    (dict(num_particles=INF), r"num_particles must be >= 1 \(an integer\), got inf"),
    (dict(init_hypotheses=2.5), r"init_hypotheses and depth_size must be >= 1 \(integers\), got 2.5"),
    (dict(variant="rgbx"), r"variant must be one of \('rgb', 'rgbd', 'plusplus', 'gt_box', 'single_frame'\), "
                           r"got 'rgbx'"),
    (dict(variant="single_frame"), r"variant 'single_frame' is the single-frame baseline.*rbpf.api.build_tracker"),
])
def test_out_of_range_and_non_finite_filter_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match) as e:
        FilterConfig(**kwargs)
    assert _one_line(e).startswith("filter config: ")


def test_the_documented_sentinels_and_alpha_s_ends_are_still_accepted():
    for alpha in (0, 0.0, 1, 1.0, np.float32(0.25)):  # conf/experiment/ablate_alpha sweeps 0,0.25,...,1
        FilterConfig(alpha=alpha)
    FilterConfig(lost_threshold=None, box_check_iou=None, depth_check=None, redetect_every=None,
                 init_box_sigma=None, box_sigma=None, box_fill=None, rotation_sigma_deg=0.0,
                 translation_sigma=[0, 0, 0], num_particles=np.int64(3))


@pytest.mark.parametrize("override, match", [
    ("filter.alpha=3.0", r"filter config: alpha must be in \[0, 1\]"),
    ("filter.similarity_sigma=inf", "filter config: similarity_sigma and depth_sigma must be > 0 and finite"),
    ("filter.translation_sigma=[inf,0,0]", "filter config: translation_sigma must be 3 finite stds >= 0"),
    ("filter.variant=rgbx", "filter config: variant must be one of .*'single_frame'"),
])
def test_bad_filter_settings_of_a_track_job_fail_before_any_work(tmp_path, override, match):
    from trainers.track import track

    with pytest.raises(ValueError, match=match) as e:
        track(_track_cfg(override), tmp_path / "run")  # before the models are looked for
    _one_line(e)
    assert not any((tmp_path / "run").iterdir())


def test_a_bad_alpha_reaches_the_command_line_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "trainers.track", "preset=smoke", f"paths.outputs={tmp_path}",
                           "filter.alpha=3.0"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("track: ValueError: filter config: alpha must be in [0, 1]") and "3.0" in last, last


@pytest.mark.parametrize("settings, match", [
    (dict(alpha=5), r"filter config: alpha must be in \[0, 1\].*got 5"),
    (dict(variant="rgbx"), r"variant must be one of .*'single_frame'"),
    (dict(variant="single_frame", similarity_sigma=INF), "similarity_sigma and depth_sigma must be > 0 and finite"),
])
def test_bad_api_settings_are_refused_before_any_model_loads(tmp_path, settings, match):
    from rbpf.api import Tracker

    with pytest.raises(ValueError, match=match) as e:
        Tracker.load(tmp_path / "no-models", **settings)  # not FileNotFoundError: the settings are checked first
    _one_line(e)


def test_a_single_frame_tracker_built_from_bad_settings_is_refused():
    from types import SimpleNamespace

    from rbpf.api import build_tracker

    ae, book = _parts()
    obj = SimpleNamespace(name="obj", diameter=book.meta["diameter"])
    with pytest.raises(ValueError, match="similarity_sigma and depth_sigma must be > 0 and finite") as e:
        build_tracker({"variant": "single_frame", "similarity_sigma": INF}, ae, book, obj)  # rot err 147°, rc 0
    _one_line(e)


@pytest.mark.parametrize("box", ["38,35,78,64", {"x0": 38, "y0": 35, "x1": 78, "y1": 64}, ["a", 35, 78, 64],
                                 object()])
def test_a_box_that_is_not_numbers_is_refused_by_the_api_naming_box(box):
    from types import SimpleNamespace

    from rbpf.api import Tracker

    ae, book = _parts()
    tracker = Tracker(SingleFrameEstimator(ae, book), SimpleNamespace(origin_offset=np.zeros(3)))
    with pytest.raises(ValueError, match=r"box must be 4 numbers x0, y0, x1, y1 \(pixels\)") as e:
        tracker.step(IMAGE, K, box=box)
    _one_line(e)
    assert tracker.step(IMAGE, K, box=BOX).R is not None  # the same tracker with a box of numbers


@pytest.mark.parametrize("entry", ["track", "evaluate"])
def test_bad_single_frame_settings_fail_before_any_model_loads(tmp_path, entry):
    """The single-frame baseline's settings are checked with the filter's, before any model is loaded (they were
    refused only once the models had loaded)."""
    from conftest import compose
    from trainers.evaluate import _validate
    from trainers.track import validate

    cfg = compose(entry, ["filter=single_frame", "filter.similarity_sigma=inf", f"paths.outputs={tmp_path}"])
    with pytest.raises(ValueError, match=r"similarity_sigma and depth_sigma must be > 0 and finite") as e:
        (validate if entry == "track" else _validate)(cfg)
    _one_line(e)
    (validate if entry == "track" else _validate)(compose(entry, ["filter=single_frame", f"paths.outputs={tmp_path}"]))
