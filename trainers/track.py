"""Hydra entry point: track one object through one sequence with one filter variant, evaluate, write results.

    python -m trainers.track filter=<rgb|rgbd|plusplus|gt_box|single_frame> object=default preset=cpu \\
        data=<synthetic|synthetic_easy|synthetic_hard|ycbv|tless|ycb_video|video> [key=value ...]
    python -m trainers.track -m experiment=ablate_particles [hydra/launcher=joblib]

Flow: the object (``conf/object``), the encoder + codebook of ``paths.models`` (``trainers.train``), the
sequence (synthetic ones are rendered once into ``paths.sequences/<object>/<hash>/`` and re-used), the filter
(``conf/filter`` + ``conf/preset/track``), every frame tracked with re-initialisation from the next frame's
box after a failure. Boxes come from the dataset's annotated 2D box (a detector stand-in), the first frame's
box, or a detections file (the ``boxes`` config group, ``conf/boxes``); ground-truth poses are used only for evaluation
(and by the benchmark-only ``plusplus`` source ``noisy_gt``), and a sequence without them (``data=video``) gets
poses and diagnostics only.

The run folder gets ``estimates.csv`` (BOP results: ``scene_id,im_id,obj_id,score,R,t,time``; R row-major,
t in mm), ``metrics.json``, ``diagnostics.csv`` (per frame), ``distances.npz`` (per-frame ADD / ADD-S),
``auc_add.png`` / ``auc_adds.png`` / ``coverage.png`` / ``rotation_distribution.png`` and, with
``output.save_overlay=true``, ``overlay.mp4`` (streamed; ``overlay.gif`` with ``output.overlay_format=gif``);
BOP data also gives ``rbpf-<variant>_<dataset>-<split>.csv``; ``run.json`` (the manifest, :mod:`trainers.jobs`) says whether
the run is complete. A failed job of a multirun records its one-line error there and lets the sweep continue
(the sweep then exits with 1); a failed single run exits with 1.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from datamodules.bop import BopSequence, write_estimates
from datamodules.synthetic import SequenceConfig, synthetic_scene
from rbpf import viz
from rbpf.api import build_tracker as _build_tracker
from rbpf.api import check_filter_settings
from rbpf.api import load_models as _load_models
from rbpf.evaluation import CoverageSpec, evaluate_sequence, vsd_errors
from rbpf.filter import NoisyGroundTruthSource, SingleFrameSource
from rbpf.filter.sources import resolve_box_fill
from rbpf.io import atomic_path, json_safe, write_json, write_text
from rbpf.precision import usable_device
from rbpf.render import LazyRenderer
from rbpf.rotations import egocentric_to_allocentric
from rbpf.tracking import (Callback, DetectionBoxes, DiagnosticsRecorder, DistributionSnapshot, EvaluationRecorder,
                           FirstFrameBox, OverlayRecorder, StandInBoxes, run_sequence)
from trainers.jobs import build_object, check_settings, log_to_loggers, make_loggers, run_task

log = logging.getLogger(__name__)

__all__ = ["track", "run_job", "main", "load_models", "sequence_config", "open_sequence", "filter_settings", "preset_filter",
           "build_tracker", "TrackError"]

_SOURCE_KINDS = ("noisy_gt", "single_frame")


class TrackError(RuntimeError):
    """A tracking run cannot start (missing models, bad config); the message is one line."""


# -- inputs ---------------------------------------------------------------------------------------------
def load_models(cfg: DictConfig, obj, device="cpu"):
    """:func:`rbpf.api.load_models` of ``paths.models``; a missing file names the training command.

    Raises:
        TrackError: a file is missing. CodebookMismatchError: the codebook belongs to another encoder / mesh.
    """
    models = Path(cfg.paths.models)
    if not (models / "encoder.pt").is_file():
        raise TrackError(f"missing {models / 'encoder.pt'}: train the encoder and its codebook first with "
                         f"`{models_command(cfg, 'trainers.train')}` (or set paths.models)")
    if not (models / "codebook.pt").is_file():
        raise TrackError(f"missing {models / 'codebook.pt'}: build the codebook of its encoder with "
                         f"`{models_command(cfg, 'trainers.codebook')}`")
    return _load_models(models, obj, device)


def _override_value(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_override_value(x) for x in v) + "]"
    return str(v)


def models_command(cfg: DictConfig, tool: str) -> str:
    """The command line of ``tool`` (``trainers.train`` / ``trainers.codebook``) that makes the models this run
    looks for: the object's config group (``object=bop`` for a dataset's object, ``object=<name>`` for one of
    ``conf/object/``, else ``object=default``) with every field that differs from the group's file as an
    override, the preset, and the output places that differ from the defaults."""
    o = OmegaConf.to_container(cfg.object, resolve=True)
    conf = Path(__file__).resolve().parents[1] / "conf" / "object"
    group = "bop" if {"bop_root", "obj_id"} <= set(o) else str(o["name"]) if (conf / f"{o['name']}.yaml").is_file() \
        else "default"
    args = [f"object={group}"]
    try:
        base = OmegaConf.load(conf / f"{group}.yaml")
        if "obj_id" in o and "obj_id" in base:
            base.obj_id = o["obj_id"]
        base = OmegaConf.to_container(base, resolve=True)
    except Exception:  # (an unreadable group file: the group alone)
        base = {}
    first = [k for k in ("bop_root", "obj_id") if k in o]  # the dataset and the object first, as the README
    args += [f"object.{k}={_override_value(o[k])}" for k in first + [k for k in base if k not in first]
             if k in o and (k == "obj_id" or o[k] != base.get(k))]
    args.append(f"preset={cfg.preset_name}")
    models = Path(cfg.paths.models)
    if str(cfg.paths.outputs) != "outputs":
        args.append(f"paths.outputs={cfg.paths.outputs}")
    if models != Path(cfg.paths.outputs) / "models" / str(o["name"]) / str(cfg.preset_name):
        args.append(f"paths.models={models}")
    return f"python -m {tool} " + " ".join(args)


def sequence_config(cfg: DictConfig) -> SequenceConfig:
    """``cfg.data`` (a synthetic preset) as a :class:`SequenceConfig`."""
    return SequenceConfig.from_mapping(OmegaConf.to_container(cfg.data, resolve=True))


def open_sequence(cfg: DictConfig, obj, renderer=None):
    """The sequence of ``cfg.data`` and the object id to track in it.

    Ground truth comes in the frame of ``obj`` (the frame of its codebook and of the metrics): a dataset
    reader gets ``obj.origin_offset`` when the object is recentred (``object.recentre``) and converts the
    dataset's poses; a synthetic scene is rendered from ``obj`` itself, so its poses are in that frame
    already. The sequence's ``origin_offset`` is what :func:`track` converts the estimates back with.

    Returns: ``(sequence, obj_id, scene_id)``; ``sequence[i]`` is a :class:`rbpf.frame.Frame`.
    """
    data = OmegaConf.to_container(cfg.data, resolve=True)
    target = data.get("_target_", "")
    if target.endswith("SequenceConfig"):
        scene = synthetic_scene(sequence_config(cfg), obj, cfg.paths.sequences, renderer)
        seq = BopSequence.from_scene_dir(scene, obj_id=1, box=cfg.boxes.kind)
        obj_id = 1 if cfg.track.obj_id is None else int(cfg.track.obj_id)
        return seq, obj_id, seq.scene_id
    if target.endswith("VideoSequence"):  # a user's own footage: no ground truth, one object
        offset = [float(v) for v in obj.origin_offset] if obj.origin_offset.any() else None
        seq = hydra.utils.instantiate(cfg.data, origin_offset=offset)  # estimates.csv: in the mesh file's frame
        return seq, 1 if cfg.track.obj_id is None else int(cfg.track.obj_id), seq.scene_id
    obj_id = int(cfg.track.obj_id if cfg.track.obj_id is not None else data["obj_id"])
    kwargs = {"obj_id": obj_id}
    if obj.origin_offset.any():
        kwargs["origin_offset"] = [float(v) for v in obj.origin_offset]
    if target.endswith("BopSequence"):
        kwargs["box"] = cfg.boxes.kind
    seq = hydra.utils.instantiate(cfg.data, **kwargs)
    return seq, obj_id, int(getattr(seq, "scene_id", 0) or 0)


class _Tracked(Callback):
    """The record of every frame as it is tracked (what a failure midway still writes out)."""

    def __init__(self) -> None:
        self.records: list = []

    def on_frame(self, tracker, result) -> None:
        self.records.append(result.record)


def target_is_synthetic(cfg: DictConfig) -> bool:
    """Whether ``cfg.data`` is a synthetic sequence (rendered into the cache) rather than a dataset."""
    return str(cfg.data.get("_target_", "")).endswith("SequenceConfig")


def filter_settings(cfg: DictConfig) -> tuple[dict, dict | None]:
    """``cfg.filter`` split into the :class:`FilterConfig` keys and the PoseRBPF++ ``source`` node."""
    values = OmegaConf.to_container(cfg.filter, resolve=True)
    source = values.pop("source", None)
    return values, source


def preset_filter(preset: str = "cpu", variant: str = "rgb", overrides: list[str] | tuple = ()) -> dict:
    """The filter settings ``python -m trainers.track preset=<preset> filter=<variant> [overrides]`` tracks with,
    as keyword arguments of :meth:`rbpf.Tracker.load` (``variant`` and ``device`` left out: they are its own
    arguments). :class:`rbpf.filter.FilterConfig`'s defaults are the paper's filter; a preset adds its numbers
    (the ``cpu`` preset: 100 particles, the start-box and depth checks, re-detection, the box likelihood), so
    this is how the Python API tracks as the command line does.

    Example: ``Tracker.load(models, variant="rgb", **preset_filter("cpu", "rgb"))``
    """
    from rbpf.api import SINGLE_FRAME_KEYS
    from trainers.demo import compose_config

    values, _ = filter_settings(compose_config("track", [f"preset={preset}", f"filter={variant}", *overrides]))
    values.pop("variant", None)
    values.pop("device", None)
    if variant == "single_frame":  # the baseline takes only its own few settings
        values = {k: v for k, v in values.items() if k in SINGLE_FRAME_KEYS}
    return values


#: Where boxes come from: the options of the ``boxes`` config group (conf/boxes), as ``boxes.source``.
BOX_SOURCES = ("gt", "bop_detections", "csv", "first")


def build_boxes(cfg: DictConfig, scene_id: int, obj_id: int):
    """The box source of ``boxes=<gt|bop_detections|csv|first>``: the dataset's annotated boxes (a detector
    stand-in), the first frame's box given on the command line (``boxes.first=[x0,y0,x1,y1]``), or each frame's
    best detection of the object at or above ``boxes.min_score`` from ``boxes.file`` (a BOP detections JSON, a
    one-video CSV, or a dataset CSV; the last two filtered by scene and object)."""
    from datamodules.detections import read_best_detections

    bx = cfg.boxes
    source = str(bx.source)
    if source == "gt":
        return StandInBoxes(bx.min_visib_fract, bx.centre_noise, bx.scale_noise, bx.seed)
    if source == "first":
        return FirstFrameBox([float(v) for v in bx.first])
    table = read_best_detections(bx.file, source, scene_id, obj_id, min_score(bx))
    log.info("boxes: %d images with a detection in %s", len(table), bx.file)
    return DetectionBoxes(table)


def warn_if_not_consecutive(im_ids, variant: str, where) -> bool:
    """Warn (and return True) when a temporal filter is given images that are not consecutive video frames:
    image ids whose median step is above 1 (BOP'19's test subset unzips to ``test/`` as the full video split
    does). The constant-velocity motion model and the rotation blur assume consecutive frames."""
    ids = np.asarray(list(im_ids))
    if variant == "single_frame" or len(ids) < 3:
        return False
    step = float(np.median(np.diff(ids)))
    if step <= 1:
        return False
    log.warning("%s: image ids step by %g (median; %s …): not consecutive video frames (a test subset?); the "
                "filter's motion model assumes them: track the full video split (e.g. ycbv_test_all.zip) or use "
                "filter=single_frame", where, step, ", ".join(str(i) for i in ids[:4]))
    return True


def _is_video(data) -> bool:
    """Whether a sequence, or the ``data`` node that makes it, is a user's video (no annotations at all)."""
    from datamodules.video import VideoSequence

    if isinstance(data, VideoSequence):
        return True
    target = data.get("_target_", "") if isinstance(data, (dict, DictConfig)) else ""
    return str(target) == f"{VideoSequence.__module__}.{VideoSequence.__name__}"


def _check_detections_match(boxes, seq, n: int, cfg: DictConfig, scene_id: int, obj_id: int) -> None:
    """A detections file none of whose boxes falls on one of the ``n`` frames tracked: an error for a video
    (nothing would be tracked at all), a warning for a dataset (a detector may miss an object in a scene)."""
    if not isinstance(boxes, DetectionBoxes):
        return
    frames = set(getattr(seq, "im_ids", range(n))[:n])  # (a sequence of another kind: positions)
    if frames & set(boxes.boxes):
        return
    found = (f"are on image ids {min(boxes.boxes)}–{max(boxes.boxes)}" if boxes.boxes else "are none")
    score = "" if cfg.boxes.min_score is None else f" scoring at least boxes.min_score={cfg.boxes.min_score}"
    message = (f"boxes.file {cfg.boxes.file}: no box on the {n} tracked frames (image ids {min(frames)}–"
               f"{max(frames)}); its boxes of object {obj_id} in scene {scene_id}{score} {found}: check "
               f"track.obj_id, data.scene_id, boxes.min_score and the file's im_id column")
    if _is_video(seq):
        raise TrackError(message)
    log.warning(message)


def _bop_copy_name(cfg: DictConfig, seq, variant: str) -> str | None:
    """The name bop_toolkit parses for the copy of ``estimates.csv`` of a dataset sequence
    (``test_primesense`` → ``tless-test-primesense``), None for a synthetic or video one, or (with a warning)
    for a dataset folder whose name bop_toolkit cannot parse: known before tracking, so no work is lost."""
    if not isinstance(seq, BopSequence) or target_is_synthetic(cfg):
        return None
    from datamodules.bop_protocol import bop_results_name

    try:
        return bop_results_name(f"rbpf-{variant}", Path(seq.root).name, seq.split)
    except ValueError as exc:
        log.warning("track: no BOP-named copy of estimates.csv: %s", exc)
        return None


def min_score(bx) -> float:
    """``boxes.min_score`` as a threshold: null keeps every detection."""
    return float("-inf") if bx.min_score is None else float(bx.min_score)


def validate_boxes(bx, sources=BOX_SOURCES, error=None) -> None:
    """One-line errors for the ``boxes`` node: a known option among ``sources``, its file or first box given."""
    error = error or TrackError
    if bx.source not in sources:
        raise error(f"boxes must be one of {list(sources)} (conf/boxes), got boxes.source={bx.source!r}")
    if bx.source in ("bop_detections", "csv"):
        if not bx.file:
            raise error(f"boxes={bx.source} needs boxes.file=<detections file>")
        if not Path(str(bx.file)).is_file():
            raise error(f"boxes.file: missing {bx.file} (boxes={bx.source})")
    if bx.source == "first" and (bx.first is None or len(bx.first) != 4):
        raise error(f"boxes=first needs boxes.first=[x0,y0,x1,y1] (pixels), got {bx.first}")
    if bx.source == "first":
        try:
            x0, y0, x1, y1 = (float(v) for v in bx.first)
        except (TypeError, ValueError):
            raise error(f"boxes.first must be 4 numbers [x0,y0,x1,y1] (pixels), got {list(bx.first)}") from None
        if not (x0 < x1 and y0 < y1):
            raise error(f"boxes.first must be the corners [x0,y0,x1,y1] with x1 > x0 and y1 > y0 (not x, y, width, "
                        f"height), got {list(bx.first)}")
    if bx.min_score is not None and not isinstance(bx.min_score, (int, float)):
        raise error(f"boxes.min_score must be a number or null (every detection), got {bx.min_score!r}")
    try:
        StandInBoxes(bx.min_visib_fract, bx.centre_noise, bx.scale_noise, bx.seed)
    except (TypeError, ValueError) as exc:
        raise error(str(exc)) from None


def validate(cfg: DictConfig) -> None:
    """Check the filter and box settings before any model is loaded or frame read (one-line errors)."""
    values, _ = filter_settings(cfg)
    check_filter_settings(values)  # a bad filter setting fails here (single_frame's too), not after models load
    try:
        usable_device(values.get("device", "cpu"), "filter.device")  # single_frame too
    except ValueError as exc:
        raise TrackError(str(exc)) from None
    validate_boxes(cfg.boxes)
    if str(cfg.boxes.source) == "gt" and _is_video(cfg.data):
        raise TrackError("boxes=gt takes the annotated boxes, and a video (data=video) has none: start from "
                         "boxes=first boxes.first=[x0,y0,x1,y1] or boxes=csv boxes.file=<detections.csv>")
    if cfg.output.overlay_format not in ("gif", "mp4"):
        raise TrackError(f"output.overlay_format must be 'gif' or 'mp4', got {cfg.output.overlay_format!r}")
    positive = lambda v: 0 < float(v) < math.inf
    ev = cfg.evaluation
    check_settings((
        ("track.max_frames", cfg.track.max_frames, lambda v: v is None or int(v) >= 1, "null or >= 1"),
        ("output.overlay_every", cfg.output.overlay_every, lambda v: int(v) >= 1, ">= 1 (every n-th frame)"),
        ("output.overlay_fps", cfg.output.overlay_fps, positive, "a number > 0"),
        ("evaluation.baseline_sigma_deg", ev.baseline_sigma_deg, positive, "> 0 (degrees)"),
        ("evaluation.vsd_delta", ev.vsd_delta, positive, "> 0 (metres)"),
        ("evaluation.vsd_tau", ev.vsd_tau, positive, "> 0 (metres)"),
        ("evaluation.distribution_frame", ev.distribution_frame, lambda v: v is None or int(v) >= 0,
         "null (the middle frame) or a frame index >= 0")), TrackError)
    if cfg.evaluation.vsd and (cfg.data.get("load_depth") is False or (_is_video(cfg.data) and not cfg.data.get("depth"))):
        raise TrackError("evaluation.vsd=true needs depth images: set data.load_depth=true (a dataset) or "
                         "data.depth=<folder> (a video)")
    object_id, data_id = cfg.object.get("obj_id"), cfg.data.get("obj_id")
    if cfg.track.obj_id is None and None not in (object_id, data_id) and int(object_id) != int(data_id):
        raise TrackError(f"data.obj_id={data_id} but object.obj_id={object_id}: the encoder of object {object_id} "
                         f"would track object {data_id}; set data.obj_id={object_id} (or track.obj_id)")


def build_tracker(cfg: DictConfig, encoder, codebook, obj, obj_id: int, renderer_fn):
    """The tracker of ``cfg.filter`` (:func:`rbpf.api.build_tracker`), with the PoseRBPF++ pose source of
    ``filter.source``.

    Args:
        obj_id: the tracked object's id in the dataset (for the ``noisy_gt`` pose source).
        renderer_fn: returns the shared :class:`rbpf.render.Renderer` (created on first use).
    """
    values, source = filter_settings(cfg)
    # once, for the tracker and the single-frame pose source alike (None → the codebook views' fill)
    values["box_fill"] = resolve_box_fill(values["box_fill"], codebook, obj.diameter, obj.name)
    pose_source = None
    if values["variant"] == "plusplus":
        if source is None or source.get("kind") not in _SOURCE_KINDS:
            raise TrackError(f"filter.source.kind must be one of {_SOURCE_KINDS} for variant plusplus, "
                             f"got {None if source is None else source.get('kind')!r}")
        if source["kind"] == "noisy_gt":
            pose_source = NoisyGroundTruthSource(obj_id, source["rotation_noise_deg"], source["translation_noise"],
                                                 source["dropout"], source["seed"])
        else:  # cfg.filter holds every FilterConfig field (its schema); build_tracker checks them below
            pose_source = SingleFrameSource(encoder, codebook, values["box_fill"], values["bf16_encoder"],
                                            values["device"])
    return _build_tracker(values, encoder, codebook, obj, renderer_fn, pose_source)


# -- the run --------------------------------------------------------------------------------------------
def track(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Track the configured sequence, evaluate it and write every output into ``run_dir``.

    Returns:
        the ``metrics.json`` content: evaluation metrics, ``coverage`` curves, ``variant``, ``num_particles``,
        ``encoder`` (path and training step), ``object``, ``sequence``, ``n_frames_tracked``.
    """
    from tqdm import tqdm

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    validate(cfg)
    torch.manual_seed(int(cfg.seed))
    obj = build_object(cfg.object)
    variant = str(cfg.filter.variant)
    encoder, codebook = load_models(cfg, obj, str(cfg.filter.device))
    # a missing logger extra fails now, not after the whole sequence; after the models, whose absence is the
    # commoner mistake and is then told before the loggers' imports (Lightning's: seconds)
    loggers = make_loggers(cfg, run_dir)
    renderer_fn = LazyRenderer(128, 128)  # made on first use, shared by every part of the run

    try:
        needs_render = "SequenceConfig" in str(cfg.data.get("_target_", ""))
        seq, obj_id, scene_id = open_sequence(cfg, obj, renderer_fn() if needs_render else None)
        if variant == "rgbd" and getattr(seq, "depths", True) is None:  # a VideoSequence without data.depth
            raise TrackError(f"filter=rgbd needs depth images: set data.depth=<folder of depth images> for {seq.path}")
        tracker = build_tracker(cfg, encoder, codebook, obj, obj_id, renderer_fn)
        warn_if_not_consecutive(getattr(seq, "im_ids", ()), variant, getattr(seq, "scene_dir", cfg.data.get("_target_")))
        n = len(seq) if cfg.track.max_frames is None else min(len(seq), int(cfg.track.max_frames))
        if n == 0:
            raise TrackError(f"the sequence {cfg.data.get('_target_')} has no frames")
        spec = CoverageSpec(baseline_sigma_deg=float(cfg.evaluation.baseline_sigma_deg))
        evaluation_cb = EvaluationRecorder(codebook.grid, spec, bool(cfg.evaluation.coverage), bool(cfg.evaluation.vsd))
        diagnostics = DiagnosticsRecorder(getattr(seq, "origin_offset", None))  # poses as estimates.csv has them
        snapshot = DistributionSnapshot(n // 2 if cfg.evaluation.distribution_frame is None
                                        else int(cfg.evaluation.distribution_frame))
        callbacks = [evaluation_cb, diagnostics, snapshot]
        overlay = None
        if cfg.output.save_overlay:
            stream = viz.VideoStream(run_dir / "overlay.mp4", float(cfg.output.overlay_fps)) \
                if cfg.output.overlay_format == "mp4" else None
            overlay = OverlayRecorder(obj, renderer_fn, int(cfg.output.overlay_every), stream)
            callbacks.append(overlay)
        boxes = build_boxes(cfg, scene_id, obj_id)
        _check_detections_match(boxes, seq, n, cfg, scene_id, obj_id)
        bop_name = _bop_copy_name(cfg, seq, variant)
        progress = lambda it: tqdm(it, total=n, desc=f"track {obj.name} {variant}", unit="frame",
                                   disable=not cfg.track.progress)
        tracked = _Tracked()
        try:
            results = run_sequence(tracker, seq, boxes, obj_id, [tracked, *callbacks], max_frames=n, progress=progress)
        except Exception:  # keep the frames tracked so far: their poses and diagnostics, then fail the run
            write_estimates(run_dir / "estimates.partial.csv", tracked.records, scene_id, obj_id,
                            getattr(seq, "origin_offset", None))
            diagnostics.write(run_dir / "diagnostics.partial.csv")
            log.error("track: failed after %d of %d frames; their poses and diagnostics are in %s/*.partial.csv",
                      len(tracked.records), n, run_dir)
            raise
        # Estimates are in the model frame; written in the frame of the sequence's own ground truth.
        # every tracked frame with an estimate gets a row, annotated or not (metrics use the annotated ones);
        # written before scoring, so that a failure there loses no tracked frame
        estimates = write_estimates(run_dir / "estimates.csv", [r.record for r in results], scene_id, obj_id,
                                    getattr(seq, "origin_offset", None))
        if bop_name is not None:
            write_text(run_dir / bop_name, estimates.read_text())
        diagnostics.write(run_dir / "diagnostics.csv")
        records = evaluation_cb.records
        evaluation = None
        if records:  # metrics only where ground truth exists
            evaluation = _evaluate(cfg, records, np.stack(evaluation_cb.gt), evaluation_cb.visib,
                                   evaluation_cb.views, obj, renderer_fn, spec)
            metrics = dict(evaluation.metrics)  # lost_visible_share: over the frames the median errors score
        else:
            log.info("no ground truth of object %d in the %d tracked frames: poses and diagnostics only", obj_id,
                     len(results))
            steps = [r.step_s for r in results]
            n_estimates = int(sum(r.estimate is not None for r in results))
            metrics = {"fps": len(steps) / sum(steps) if sum(steps) > 0 and n_estimates else None,
                       "n_lost": int(sum(r.record.lost for r in results)), "n_estimates": n_estimates}
            if not n_estimates:
                log.warning("track: no estimate in the %d frames: no frame had a box to start from (boxes=%s)",
                            len(results), cfg.boxes.source)
        metrics.update({
            "variant": variant, "num_particles": None if variant == "single_frame" else int(cfg.filter.num_particles),
            "object": obj.name, "preset": cfg.preset_name, "n_frames_tracked": len(results),
            "n_frames_annotated": len(records),
            "encoder": {"path": str(Path(cfg.paths.models) / "encoder.pt"),
                        "global_step": encoder.extra.get("global_step"),
                        "input_size": encoder.hparams()["input_size"], "grid_step_deg": codebook.grid.step_deg,
                        "codebook_key": codebook.key[:16]},
            "sequence": str(getattr(seq, "scene_dir", cfg.data.get("_target_"))),
            "coverage": None if evaluation is None else evaluation.coverage,
        })
        if evaluation is not None:
            with atomic_path(run_dir / "distances.npz") as tmp, tmp.open("wb") as f:
                np.savez(f, add=evaluation.add, adds=evaluation.adds, im_id=np.array([r.im_id for r in records]),
                         lost=np.array([r.lost for r in records]), diameter=obj.diameter)
            if cfg.output.plots:
                _plots(run_dir, variant, evaluation, snapshot.snapshot, codebook)
        if overlay is not None and overlay.images:
            viz.write_animation(overlay.images, run_dir / "overlay.gif", fps=float(cfg.output.overlay_fps))
        write_json(run_dir / "metrics.json", json_safe(metrics))  # first: a logger that fails loses nothing
        log_to_loggers(loggers, cfg, metrics, diagnostics.rows)
        return metrics
    finally:
        renderer_fn.close()


def _evaluate(cfg, records, gt, visib, views, obj, renderer_fn, spec):
    """``evaluate_sequence`` (+ VSD errors when ``evaluation.vsd``: ``views`` holds (depth, intrinsics))."""
    vsd = None
    if cfg.evaluation.vsd:
        if any(depth is None for depth, _ in views):
            raise TrackError("evaluation.vsd=true needs depth images in every frame (data.load_depth)")
        renderer = renderer_fn()
        errors = []
        for rec, pose, (depth, K) in zip(records, gt, views):
            def render_depth(T, K=K):
                return renderer.render([(obj, T)], K, depth_only=True).depth

            errors.append(vsd_errors([rec], pose[None], [depth], render_depth, float(cfg.evaluation.vsd_delta),
                                     float(cfg.evaluation.vsd_tau), intrinsics=K)[0])
        vsd = np.asarray(errors)
    return evaluate_sequence(records, gt, obj.points, obj.diameter, visib_fract=visib, vsd=vsd, spec=spec,
                             symmetry=obj.symmetry, min_visib_fract=float(cfg.boxes.min_visib_fract))


def _plots(run_dir: Path, variant: str, evaluation, snapshot, codebook) -> None:
    m = evaluation.metrics
    viz.plot_auc_curves({variant: evaluation.add}, run_dir / "auc_add.png", "ADD", aucs={variant: m["add_auc"]})
    viz.plot_auc_curves({variant: evaluation.adds}, run_dir / "auc_adds.png", "ADD-S", aucs={variant: m["adds_auc"]})
    cov = evaluation.coverage
    if cov:
        curves = {}
        for name in ("filter", "gaussian_baseline"):
            for thr, share in cov.get(name, {}).items():
                label = f"{variant if name == 'filter' else 'Gaussian'} {thr}"
                curves[label] = (cov["percentiles"], share)
        viz.plot_coverage_curves(curves, run_dir / "coverage.png", title=f"rotation coverage ({variant})")
    if snapshot is not None:
        summary, pose, t = snapshot
        allo = egocentric_to_allocentric(torch.as_tensor(pose[:3, :3]), torch.as_tensor(t, dtype=torch.float64))
        gt_bin, _ = codebook.grid.nearest(allo[None].float())
        az, el, _ = codebook.grid.angles(gt_bin)[0].tolist()
        viz.plot_rotation_distribution(summary.numpy(), codebook.grid, run_dir / "rotation_distribution.png",
                                       gt_angles=(az, el), title=f"{variant}: rotation distribution")


# -- Hydra ----------------------------------------------------------------------------------------------
def run_job(cfg: DictConfig, run_dir: str | Path, multirun: bool) -> tuple[int, dict | None]:
    """:func:`track` under the failure policy of :func:`trainers.jobs.run_task`; logs the headline metrics.
    Returns the exit code and the metrics (None when the job failed)."""
    code, metrics = run_task("track", track, cfg, run_dir, multirun)
    if metrics is not None:
        keys = ("add_auc", "adds_auc", "add_acc_10", "rot_err_deg", "trans_err_cm", "n_lost", "reinit_count", "fps")
        log.info("metrics\n%s", json.dumps({k: metrics.get(k) for k in keys} | {"run_dir": str(run_dir)}, indent=2))
    return code, metrics


@hydra.main(config_path="../conf", config_name="track", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    """Returns ``metrics[optimized_metric]`` (NaN for a failed job), the objective of a Hydra sweeper such
    as Optuna (``hydra/sweeper=optuna``, see conf/hparams_search/optuna_sigmas.yaml)."""
    hc = HydraConfig.get()
    code, metrics = run_job(cfg, hc.runtime.output_dir, hc.mode == RunMode.MULTIRUN)
    if code:
        sys.exit(code)
    name = cfg.get("optimized_metric")
    if name is None:
        return None
    value = None if metrics is None else metrics.get(str(name))
    return float(value) if isinstance(value, (int, float)) and value is not None else float("nan")


def missing_sweeper(argv: list[str]) -> str | None:
    """The one-line error for an ``hparams_search=<name>`` on the command line whose Hydra sweeper plugin (the
    ``override /hydra/sweeper: <kind>`` of ``conf/hparams_search/<name>.yaml``) is not installed, else None: Hydra
    would say it in several lines, without the extra that installs it."""
    import importlib.util

    import yaml

    for arg in argv:
        key, _, name = arg.lstrip("+").partition("=")
        path = Path(__file__).resolve().parents[1] / "conf" / "hparams_search" / f"{name}.yaml"
        if key != "hparams_search" or not path.is_file():
            continue
        defaults = (yaml.safe_load(path.read_text()) or {}).get("defaults") or []
        kinds = [v for d in defaults if isinstance(d, dict) for k, v in d.items() if k == "override /hydra/sweeper"]
        for kind in kinds:
            if importlib.util.find_spec(f"hydra_plugins.hydra_{kind}_sweeper") is None:
                return (f"track: hparams_search={name} needs Hydra's {kind} sweeper, which is not installed: "
                        f"pip install 'rbpf[{kind}]'")
    return None


if __name__ == "__main__":
    if (problem := missing_sweeper(sys.argv[1:])) is not None:
        print(problem, file=sys.stderr)
        sys.exit(1)
    main()
