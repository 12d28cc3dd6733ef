"""trainers.track: config composition of every variant / preset / experiment, the BOP results CSV, the
detector stand-in, the end-to-end run on a tiny sequence, and the failure policy (single run vs multirun)."""

import json
from dataclasses import fields
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import CONF_DIR, compose
from datamodules.synthetic import SequenceConfig
from rbpf.evaluation import FrameRecord
from rbpf.filter import FilterConfig
from rbpf.frame import ObjectAnnotation
from datamodules.bop import read_estimates, write_estimates
from rbpf.tracking import STAGES, StandInBoxes
from trainers.track import filter_settings, track

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ("rgb", "rgbd", "plusplus", "gt_box", "single_frame")
EXPERIMENTS = sorted(p.stem for p in (Path(CONF_DIR) / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("variant", ["rgb", "rgbd", "gt_box", "single_frame"])
def test_preset_filter_gives_the_python_api_the_command_line_s_settings(variant):
    """``Tracker.load(models, variant, **preset_filter("cpu", variant))`` tracks with what ``trainers.track
    preset=cpu filter=<variant>`` does; FilterConfig's own defaults are the paper's filter (found 2026-12-25:
    the README's API example silently left out the cpu preset's box checks and re-detection)."""
    from rbpf.api import SINGLE_FRAME_KEYS
    from trainers.track import preset_filter

    values, _ = filter_settings(compose("track", ["preset=cpu", f"filter={variant}"]))
    settings = preset_filter("cpu", variant)
    assert "variant" not in settings and "device" not in settings
    if variant == "single_frame":
        assert set(settings) == set(SINGLE_FRAME_KEYS) and all(settings[k] == values[k] for k in settings)
        return
    assert FilterConfig.from_dict({**settings, "variant": variant, "device": "cpu"}) == FilterConfig.from_dict(values)
    assert settings["box_check_iou"] == 0.7 and settings["redetect_every"] == 5 and settings["num_particles"] == 100
    assert FilterConfig().box_check_iou is None  # what the dataclass alone would have left out
    assert preset_filter("cpu", variant, ["filter.num_particles=50"])["num_particles"] == 50

@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_composes_into_a_valid_filter_config(variant):
    cfg = compose("track", [f"filter={variant}", "preset=cpu"])
    values, source = filter_settings(cfg)
    assert values["variant"] == variant
    base, _ = filter_settings(compose("track", ["filter=rgb", "preset=cpu"]))
    assert set(values) == set(base)  # every variant inherits the full key set of rgb.yaml's schema
    assert set(base) == {f.name for f in fields(FilterConfig)}  # the schema holds every FilterConfig field
    if variant == "single_frame":
        assert {"similarity_sigma", "lost_threshold", "box_fill", "bf16_encoder"} <= set(values)
    else:
        assert FilterConfig.from_dict(values).variant == variant
    assert (source is not None) == (variant == "plusplus")
    if source is not None:
        assert source["kind"] == "noisy_gt" and {"rotation_noise_deg", "translation_noise", "dropout", "seed"} <= set(source)


@pytest.mark.parametrize("preset,particles", [("smoke", 20), ("cpu", 100), ("paper", 200)])
def test_preset_selects_the_filter_numbers_and_keeps_data_a_sequence_config(preset, particles):
    cfg = compose("track", [f"preset={preset}", "filter=rgbd"])
    assert cfg.preset_name == preset and cfg.filter.num_particles == particles and cfg.filter.variant == "rgbd"
    assert cfg.paths.models == f"outputs/models/default/{preset}"
    SequenceConfig.from_mapping(dict(cfg.data))  # no training keys leak into the tracking data node
    assert cfg.filter.num_particles == compose("track", [f"preset={preset}", "filter=single_frame"]).filter.num_particles


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_defines_a_sweep_whose_jobs_compose(experiment):
    cfg = compose("track", [f"experiment={experiment}"], hydra_config=True)
    params = dict(cfg.hydra.sweeper.params)
    assert params, f"experiment {experiment} sets no hydra.sweeper.params"
    for key, values in params.items():
        choices = str(values).split(",")
        assert len(choices) >= 3
        for value in choices:
            job = compose("track", [f"experiment={experiment}", f"{key}={value}"])
            values_, _ = filter_settings(job)
            if values_["variant"] != "single_frame":
                FilterConfig.from_dict(values_)


def test_particle_and_variant_sweeps_are_the_papers():
    p = compose("track", ["experiment=ablate_particles"], hydra_config=True).hydra.sweeper.params
    assert p["filter.num_particles"] == "50,100,200,400"
    v = compose("track", ["experiment=ablate_variants"], hydra_config=True).hydra.sweeper.params
    assert set(v["filter"].split(",")) == {"single_frame", "rgb", "rgbd", "plusplus"}


def test_run_and_sweep_folders_follow_the_layout():
    cfg = compose("track", ["filter=rgbd"], hydra_config=True)
    assert cfg.hydra.run.dir.startswith("outputs/track/default/rgbd/")
    from omegaconf import OmegaConf

    assert cfg.hydra.sweep.dir.startswith("outputs/multirun/")
    assert OmegaConf.to_container(cfg.hydra.sweep)["subdir"] == "${hydra.job.num}"
    assert cfg.hydra.job.chdir is False
    # two runs started within the same second (a shell loop of `&` jobs) get folders of their own: named to the
    # microsecond, not the second, so neither overwrites the other's outputs
    again = compose("track", ["filter=rgbd"], hydra_config=True)
    assert again.hydra.run.dir != cfg.hydra.run.dir and again.hydra.sweep.dir != cfg.hydra.sweep.dir
    for name in ("track", "evaluate"):
        runs = [compose(name, [], hydra_config=True).hydra.run.dir for _ in range(2)]
        assert runs[0] != runs[1]


def test_estimates_csv_round_trip_in_bop_units(tmp_path):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    records = [FrameRecord(3, R, np.array([0.1, -0.02, 0.75]), score=0.8125, time_s=0.25),
               FrameRecord(4, None, None)]  # no estimate → no row
    path = write_estimates(tmp_path / "e.csv", records, scene_id=48, obj_id=5)
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    assert len(lines) == 2
    assert lines[1].split(",")[4].split() == ["0.00000000", "-1.00000000", "0.00000000", "1.00000000", "0.00000000",
                                              "0.00000000", "0.00000000", "0.00000000", "1.00000000"]
    assert lines[1].split(",")[5] == "100.0000 -20.0000 750.0000"  # millimetres
    (row,) = read_estimates(path)
    assert (row["scene_id"], row["im_id"], row["obj_id"], row["score"], row["time"]) == (48, 3, 5, 0.8125, 0.25)
    assert np.array_equal(row["R"], R) and np.allclose(row["t"], [0.1, -0.02, 0.75])


def test_detector_stand_in_box_noise_and_misses():
    ann = ObjectAnnotation(1, np.eye(4), np.array([10.0, 20.0, 50.0, 100.0]), visib_fract=0.5)
    assert np.array_equal(StandInBoxes(0.1)(None, ann), ann.box)
    hidden = ObjectAnnotation(1, np.eye(4), ann.box, visib_fract=0.05)
    assert StandInBoxes(0.1)(None, hidden) is None
    assert StandInBoxes(0.1)(None, None) is None
    a = StandInBoxes(0.1, centre_noise=0.1, seed=1)(None, ann)
    b = StandInBoxes(0.1, centre_noise=0.1, seed=1)(None, ann)
    assert np.array_equal(a, b) and not np.array_equal(a, ann.box)
    assert np.allclose(a[2:] - a[:2], [40.0, 80.0])  # centre noise only: same size


def test_a_failure_while_scoring_keeps_the_tracked_estimates(track_overrides, tmp_path, monkeypatch):
    import trainers.track as track_module

    def broken(*args, **kwargs):
        raise RuntimeError("the scoring broke")

    monkeypatch.setattr(track_module, "_evaluate", broken)
    cfg = compose("track", track_overrides + ["filter=single_frame", "track.max_frames=4"])
    with pytest.raises(RuntimeError, match="the scoring broke"):
        track(cfg, tmp_path)
    assert [r["im_id"] for r in read_estimates(tmp_path / "estimates.csv")] == [0, 1, 2, 3]  # written before scoring
    assert (tmp_path / "diagnostics.csv").is_file() and not (tmp_path / "metrics.json").exists()


def test_track_end_to_end_outputs(track_overrides, tmp_path):
    from datamodules.bop import BopSequence
    from omegaconf import OmegaConf

    from rbpf.metrics import add
    from rbpf.objects import load_object

    cfg = compose("track", track_overrides + ["filter=rgb", "track.max_frames=8", "output.save_overlay=true",
                                              "output.overlay_every=2"])
    metrics = track(cfg, tmp_path)
    for name in ("estimates.csv", "metrics.json", "diagnostics.csv", "distances.npz", "auc_add.png", "auc_adds.png",
                 "coverage.png", "rotation_distribution.png", "overlay.mp4"):
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert {"add_auc", "adds_auc", "add_acc_10", "adds_acc_10", "rot_err_deg", "trans_err_cm", "n_frames", "n_lost",
            "reinit_count", "fps", "variant", "num_particles", "encoder", "coverage"} <= set(saved)
    assert saved["variant"] == "rgb" and saved["num_particles"] == cfg.filter.num_particles and saved["n_frames"] == 8
    assert saved["encoder"]["path"] == str(Path(cfg.paths.models) / "encoder.pt")
    assert set(saved["coverage"]) == {"filter", "gaussian_baseline", "percentiles"}
    assert metrics["add_auc"] == saved["add_auc"]
    # The CSV parses back and its poses (t in mm) reproduce the per-frame ADD of distances.npz.
    rows = read_estimates(tmp_path / "estimates.csv")
    assert [r["im_id"] for r in rows] == list(range(8)) and {r["obj_id"] for r in rows} == {1}
    dist = np.load(tmp_path / "distances.npz")
    seq = BopSequence.from_scene_dir(Path(metrics["sequence"]), obj_id=1)
    obj = load_object(OmegaConf.to_container(cfg.object, resolve=True))
    for row, d in zip(rows, dist["add"]):
        assert np.allclose(row["R"] @ row["R"].T, np.eye(3), atol=1e-6)
        gt = seq[row["im_id"]].annotation(1).pose
        assert add(obj.points, row["R"], row["t"], gt[:3, :3], gt[:3, 3]) == pytest.approx(d, abs=1e-5)
    lines = (tmp_path / "diagnostics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert {"ess", "max_similarity", "entropy", "lost", "reinit", "box_iou", "depth_violation", "redetect_gain",
            "step_ms"} <= set(header)
    assert {f"{s}_ms" for s in STAGES} <= set(header) and len(lines) == 9
    assert lines[1].split(",")[header.index("reinit")] == "True"  # the first frame initialises


def test_gt_box_and_single_frame_have_no_estimate_without_a_box(track_overrides, tmp_path):
    from conftest import OCCLUSION

    for variant in ("gt_box", "single_frame"):
        cfg = compose("track", track_overrides + [f"filter={variant}", "output.plots=false", "evaluation.coverage=false"])
        metrics = track(cfg, tmp_path / variant)
        ims = [r["im_id"] for r in read_estimates(tmp_path / variant / "estimates.csv")]
        hidden = set(range(OCCLUSION[0], OCCLUSION[0] + OCCLUSION[1]))
        assert hidden.isdisjoint(ims) and len(ims) >= 36 - len(hidden) - 6  # the ramps may hide a few more
        assert metrics["num_particles"] == (None if variant == "single_frame" else cfg.filter.num_particles)


def _run_cli(args, cwd):
    return subprocess.run([sys.executable, "-m", "trainers.track", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_missing_models_fail_a_single_run_in_one_line_but_not_a_sweep(tmp_path):
    missing = tmp_path / "no_models"
    single = _run_cli([f"paths.models={missing}", f"hydra.run.dir={tmp_path / 'run'}"], REPO)
    assert single.returncode == 1
    last = single.stderr.strip().splitlines()[-1]
    assert last.startswith("track: TrackError: missing ") and "python -m trainers.train object=default preset=cpu" in last
    sweep = _run_cli(["-m", f"paths.models={missing}", "filter=rgb,gt_box", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                     REPO)
    # the sweep runs every job, then exits non-zero because they failed
    assert sweep.returncode == 1, sweep.stderr[-2000:]
    assert "multirun: 2 of 2 jobs failed or did not finish" in sweep.stderr
    from trainers.compare import collect_runs

    runs = collect_runs(tmp_path / "sweep")
    assert [r.status for r in runs] == ["failed", "failed"]
    assert [r.overrides["filter"] for r in runs] == ["rgb", "gt_box"]
    status = json.loads((tmp_path / "sweep" / "0" / "run.json").read_text())
    assert status["status"] == "failed" and "\n" not in status["error"] and "encoder.pt" in status["error"]


def test_codebook_of_another_encoder_is_refused(trained_models, tmp_path):
    import shutil

    from rbpf.autoencoder import load_autoencoder, save_autoencoder
    from trainers.track import load_models

    shutil.copy(trained_models / "codebook.pt", tmp_path / "codebook.pt")
    enc = load_autoencoder(trained_models / "encoder.pt")
    with torch.no_grad():
        next(enc.parameters()).add_(0.01)
    save_autoencoder(enc, tmp_path / "encoder.pt")
    cfg = compose("track", ["preset=smoke", f"paths.models={tmp_path}"])
    from rbpf.objects import default_object

    with pytest.raises(ValueError, match="codebook.pt does not belong to .*encoder.pt and this object"):
        load_models(cfg, default_object())


@pytest.mark.slow
def test_tracking_multirun_logs_to_tensorboard_and_csv(tmp_path, track_overrides):
    pytest.importorskip("tensorboard", reason="the optional extra rbpf[tensorboard] is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sweep = tmp_path / "sweep"
    proc = _run_cli(["-m", *track_overrides, "logger=tensorboard", "filter=rgb,single_frame", "track.max_frames=6",
                     "output.plots=false", "evaluation.coverage=false", f"hydra.sweep.dir={sweep}"], REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for job in ("0", "1"):
        logs = sweep / job / "logs"
        events = list(logs.glob("version_*/events.out.tfevents.*"))
        assert events, f"no TensorBoard events in {logs}"
        acc = EventAccumulator(str(events[0].parent))
        acc.Reload()
        tags = set(acc.Tags()["scalars"])
        assert {"frame/max_similarity", "frame/step_ms", "add_auc"} <= tags
        assert len(acc.Scalars("frame/step_ms")) == 6  # one point per tracked frame
        rows = (next(logs.glob("version_*/metrics.csv"))).read_text().splitlines()
        assert "add_auc" in rows[0] and len(rows) >= 7
    from trainers.compare import collect_runs

    assert [r.status for r in collect_runs(sweep)] == ["ok", "ok"]


def test_a_logger_without_its_package_names_the_extra(monkeypatch):
    import builtins

    from trainers.jobs import make_loggers

    real_import = builtins.__import__

    def no_wandb(name, *args, **kwargs):
        if name.startswith("wandb"):
            raise ModuleNotFoundError("No module named 'wandb'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_wandb)
    cfg = compose("track", ["logger=wandb"])
    assert set(cfg.logger) == {"csv", "wandb"}
    with pytest.raises(ModuleNotFoundError, match=r"logger.wandb needs the optional extra: pip install 'rbpf\[wandb\]'"):
        make_loggers(cfg, "/tmp/unused")


def test_a_search_without_its_sweeper_plugin_names_the_extra(monkeypatch):
    """Without the optional extra, ``hparams_search=optuna_sigmas`` fails in one line naming it (Hydra's own
    error is five lines, "Could not find 'hydra/sweeper/optuna'", and names no extra)."""
    import importlib.util

    from trainers.track import missing_sweeper

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "hydra_plugins.hydra_optuna_sweeper" else real(name, *a))
    assert missing_sweeper(["-m", "hparams_search=optuna_sigmas", "preset=cpu"]) == (
        "track: hparams_search=optuna_sigmas needs Hydra's optuna sweeper, which is not installed: "
        "pip install 'rbpf[optuna]'")
    assert missing_sweeper(["preset=cpu", "filter=rgb"]) is None
    assert missing_sweeper(["hparams_search=no_such_search"]) is None  # Hydra's own error names the options
    monkeypatch.setattr(importlib.util, "find_spec", real)
    if real("hydra_plugins.hydra_optuna_sweeper") is not None:
        assert missing_sweeper(["hparams_search=optuna_sigmas"]) is None
    else:  # as the command line meets it
        run = _run_cli(["-m", "hparams_search=optuna_sigmas", "preset=smoke"], REPO)
        assert run.returncode == 1 and run.stderr.strip().splitlines()[-1].endswith("pip install 'rbpf[optuna]'")


def test_the_optuna_search_composes_and_the_objective_is_returned():
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="the optional extra rbpf[optuna] is not installed")
    cfg = compose("track", ["hparams_search=optuna_sigmas"], hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert set(params) == {"filter.similarity_sigma", "filter.rotation_sigma_deg"}
    assert cfg.hydra.sweeper.n_trials == 6 and cfg.optimized_metric == "add_auc"



def _read_video(path) -> int:
    import cv2

    cap, n = cv2.VideoCapture(str(path)), 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


@pytest.mark.slow
def test_tracking_a_video_without_annotations_from_detections_with_gaps(tmp_path, track_overrides, sequence_cache):
    import csv

    import cv2
    import yaml

    from datamodules.bop import BopSequence

    scene = next(sequence_cache.rglob("sequence_config.json")).parent
    seq = BopSequence.from_scene_dir(scene, obj_id=1)
    clip = tmp_path / "clip"  # a user's folder: the video, its intrinsics, detections, no annotation files
    clip.mkdir()
    K = seq[0].intrinsics
    (clip / "camera.yaml").write_text(yaml.safe_dump({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}))
    writer = cv2.VideoWriter(str(clip / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (K.width, K.height))
    with (clip / "detections.csv").open("w", newline="") as f:
        rows = csv.writer(f)
        rows.writerow(["im_id", "x0", "y0", "x1", "y1", "score"])
        for i in range(12):
            frame = seq[i]
            writer.write(cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
            if not 3 <= i < 8:  # a detector that misses frames 3-7
                rows.writerow([i, *frame.annotation(1).box.round(2).tolist(), 0.9])
    writer.release()
    overrides = [o for o in track_overrides if not o.startswith("data")] + [
        "data=video", f"data.path={clip / 'clip.mp4'}", f"data.intrinsics={clip / 'camera.yaml'}",
        "boxes=csv", f"boxes.file={clip / 'detections.csv'}", "output.save_overlay=true", "filter=rgb"]
    metrics = track(compose("track", overrides), tmp_path / "run")
    assert metrics["n_frames_tracked"] == 12 and metrics["n_frames_annotated"] == 0 and "add_auc" not in metrics
    diag = list(csv.DictReader((tmp_path / "run" / "diagnostics.csv").open()))
    assert [int(r["im_id"]) for r in diag] == list(range(12))  # every frame has a row
    assert all(r["has_estimate"] == "True" and r["tz"] != "" for r in diag)  # predicted through the gap too
    assert [r["has_box"] for r in diag].count("True") == 7
    assert len(read_estimates(tmp_path / "run" / "estimates.csv")) == 12
    assert _read_video(tmp_path / "run" / "overlay.mp4") == 12  # the streamed overlay plays back
    from trainers.track import TrackError

    # a video has no annotated boxes: boxes=gt is refused before anything loads, not run to an empty result
    with pytest.raises(TrackError, match=r"boxes=gt takes the annotated boxes, and a video .* has none"):
        track(compose("track", [o for o in overrides if not o.startswith("boxes")]), tmp_path / "gt")
    # and a detections file whose boxes fall on none of its frames is refused, naming the file and the ids
    (clip / "far.csv").write_text("im_id,x0,y0,x1,y1,score\n100,1,1,20,20,0.9\n101,1,1,20,20,0.9\n")
    far = [o for o in overrides if not o.startswith("boxes.file")] + [f"boxes.file={clip / 'far.csv'}"]
    with pytest.raises(TrackError, match=r"far\.csv: no box on the 12 tracked frames \(image ids 0–11\); .* "
                                         r"are on image ids 100–101"):
        track(compose("track", far), tmp_path / "far")


@pytest.mark.slow
def test_a_bad_frame_midway_keeps_the_frames_tracked_and_rgbd_needs_depth(tmp_path, track_overrides, sequence_cache):
    import imageio.v3 as iio
    import yaml

    from datamodules.bop import BopSequence
    from trainers.track import TrackError

    seq = BopSequence.from_scene_dir(next(sequence_cache.rglob("sequence_config.json")).parent, obj_id=1)
    folder = tmp_path / "frames"  # ffmpeg's %d.png names: 1 .. 4 good, 5 of another resolution
    folder.mkdir()
    for i in range(4):
        iio.imwrite(folder / f"{i + 1}.png", seq[i].image)
    iio.imwrite(folder / "5.png", seq[4].image[:-8])
    K = seq[0].intrinsics
    (tmp_path / "camera.yaml").write_text(yaml.safe_dump({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}))
    box = "[" + ",".join(f"{v:.1f}" for v in seq[0].annotation(1).box) + "]"
    overrides = [o for o in track_overrides if not o.startswith("data")] + [
        "data=video", f"data.path={folder}", f"data.intrinsics={tmp_path / 'camera.yaml'}", "boxes=first",
        f"boxes.first={box}", "filter=rgb"]
    with pytest.raises(ValueError, match=r"frames/5\.png: .*"):
        track(compose("track", overrides), tmp_path / "run")
    assert len(read_estimates(tmp_path / "run" / "estimates.partial.csv")) == 4  # frames 1-4 are not lost
    diag = (tmp_path / "run" / "diagnostics.partial.csv").read_text().splitlines()
    assert len(diag) == 1 + 4 and not (tmp_path / "run" / "metrics.json").exists()
    with pytest.raises(TrackError, match=r"filter=rgbd needs depth images: set data.depth="):
        track(compose("track", overrides + ["filter=rgbd"]), tmp_path / "rgbd")


def test_first_frame_box_and_detection_box_sources():
    from rbpf.camera import Intrinsics
    from rbpf.frame import Frame
    from rbpf.tracking import DetectionBoxes, FirstFrameBox

    frames = [Frame(np.zeros((40, 60, 3), np.uint8), Intrinsics(50.0, 50.0, 29.5, 19.5, 60, 40), im_id=i)
              for i in range(3)]
    first = FirstFrameBox([1, 2, 30, 20])
    assert first(frames[0], None).tolist() == [1, 2, 30, 20] and first(frames[1], None) is None
    det = DetectionBoxes({0: [1, 2, 30, 20], 2: [3, 4, 20, 30]})
    assert det(frames[1], None) is None and det(frames[2], None).tolist() == [3, 4, 20, 30]


def test_a_failed_sweep_job_lets_the_sweep_go_on_but_ctrl_c_stops_it(tmp_path):
    from omegaconf import OmegaConf

    from trainers.jobs import Terminated, read_manifest, run_task

    cfg = OmegaConf.create({"a": 1})

    def fails(exc):
        def fn(cfg, run_dir):
            raise exc
        return fn

    assert run_task("track", fails(ValueError("bad")), cfg, tmp_path / "0", multirun=True) == (0, None)
    # one job's SIGTERM (a SLURM time limit) fails that job; the others go on
    assert run_task("track", fails(Terminated("SIGTERM")), cfg, tmp_path / "1", multirun=True) == (0, None)
    with pytest.raises(SystemExit) as stop:
        run_task("track", fails(KeyboardInterrupt()), cfg, tmp_path / "2", multirun=True)
    assert stop.value.code == 130 and read_manifest(tmp_path / "2")["status"] == "failed"
    for i, (exc, code) in enumerate(((KeyboardInterrupt(), 130), (Terminated("SIGTERM"), 143), (ValueError(), 1))):
        assert run_task("track", fails(exc), cfg, tmp_path / f"single{i}", multirun=False) == (code, None)


def test_missing_models_name_the_command_that_makes_them(tmp_path):
    from trainers.track import TrackError, load_models

    cfg = compose("track", ["preset=cpu", f"paths.models={tmp_path}"])
    with pytest.raises(TrackError, match=rf"encoder\.pt: .* `python -m trainers\.train object=default preset=cpu "
                                         rf"paths\.models={tmp_path}`"):
        load_models(cfg, None)
    (tmp_path / "encoder.pt").touch()  # trained, its codebook not built (or deleted): only the codebook to build
    with pytest.raises(TrackError, match=rf"codebook\.pt: .* `python -m trainers\.codebook object=default preset=cpu "
                                         rf"paths\.models={tmp_path}`"):
        load_models(cfg, None)
    # a dataset's object: the group, every field that differs from it (T-LESS's name and meshes), the outputs
    bop = compose("track", ["preset=cpu", "object=bop", "object.bop_root=/data/tless", "object.obj_id=4",
                            "object.name=tless_obj_4", "object.models=models_cad", "paths.outputs=/nowhere"])
    with pytest.raises(TrackError, match=r"`python -m trainers\.train object=bop object\.bop_root=/data/tless "
                                         r"object\.obj_id=4 object\.name=tless_obj_4 object\.models=models_cad "
                                         r"preset=cpu paths\.outputs=/nowhere`"):
        load_models(bop, None)
    # the command as printed composes a training whose models folder is the one this run looked in
    from trainers.track import models_command

    train = compose("train", models_command(bop, "trainers.train").split()[3:])
    assert train.paths.models == bop.paths.models and train.object.models == "models_cad"


def test_images_that_are_not_consecutive_frames_are_warned_about(caplog):
    import logging

    from trainers.track import warn_if_not_consecutive

    with caplog.at_level(logging.WARNING, logger="trainers.track"):
        assert not warn_if_not_consecutive([0, 1, 2, 3, 5], "rgb", "video")  # a dropped frame is still a video
        assert not warn_if_not_consecutive([1, 7, 13, 19], "single_frame", "subset")  # no motion model
        assert warn_if_not_consecutive([1, 7, 13, 19], "rgbd", "test/000048")  # BOP'19's test subset
    (record,) = caplog.records
    assert "test/000048: image ids step by 6 (median; 1, 7, 13, 19 …): not consecutive" in record.getMessage()
