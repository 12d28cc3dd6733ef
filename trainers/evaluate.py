"""Hydra entry point: a whole BOP split, every scene and every target instance, scored by the dataset's protocol.

    python -m trainers.evaluate dataset.name=ycbv filter=rgbd preset=paper protocol.keyframes=<keyframe.txt>
    python -m trainers.evaluate dataset.name=tless dataset.split=test_primesense object.models=models_cad \\
        protocol.targets=$BOP_ROOT/tless/test_targets_bop19.json evaluation.vsd=true
    python -m trainers.evaluate ... action=collect        # merge the finished jobs into the CSV and tables again

Flow: :func:`datamodules.bop_protocol.split_jobs` lists one job per scene × object (every instance of the
object in the scene is its own target); each job tracks every frame of its scene in order with a fresh tracker
per target, its boxes from the ``boxes`` group (conf/boxes: the annotations as a detector stand-in, a BOP
detections JSON or a dataset CSV), split into one
box track per instance by :func:`rbpf.tracking.associate_boxes`; it scores the frames the protocol names
(:class:`datamodules.bop_protocol.ScoredFrames`, ground truth matched to the targets by
:func:`rbpf.evaluation.match_instances`) and writes ``tracks.csv`` (every frame of every target) and
``scores.json`` (every scored instance) into ``<output.dir>/jobs/<scene>_<obj>/`` under the manifest of
:mod:`trainers.jobs`. A job whose manifest says ``complete`` for the same config hash is skipped when the
runner is started again; a failed job records its one-line error and the run goes on. The collect step merges
every job into ``<output.dir>/<method>_<dataset>-<split>.csv`` (BOP results, one time per image) and the tables
``<output.dir>/tables.{md,csv,json}`` (+ ``tables_add.png`` / ``tables_adds.png``), where a failed job is
listed and its scored instances count as failures. With ``bop_toolkit_lib`` importable,
``evaluation.bop_toolkit=true`` also runs its ``eval_bop19_pose`` on the CSV. The run exits 1 when a job failed.

Scale-out: ``shard.count=N shard.index=i`` runs every N-th job only (e.g. ``-m shard.index=0,1,2,3
shard.count=4 action=track hydra/launcher=joblib hydra.launcher.n_jobs=4``), then ``action=collect`` once.
"""

from __future__ import annotations

import csv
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

from datamodules.bop import BopSequence, bop_box_to_xyxy, bop_object, json_field, model_points, read_models_info
from datamodules.bop_protocol import (Job, ScoredFrames, bop_results_name, check_bop_results_csv,
                                      scene_instances, split_jobs, write_dataset_csv)
from rbpf.evaluation import FrameRecord, match_below_threshold, match_instances, vsd_errors
from rbpf.api import check_filter_settings
from rbpf.precision import usable_device
from rbpf.io import atomic_path, json_safe, write_json
from rbpf.metrics import VSD_CORRECT, VSD_MIN_VISIB, add, adds, rotation_error_sym
from rbpf.objects import pose_to_mesh_frame
from rbpf.render import LazyRenderer
from rbpf.tables import YCBV_SYMMETRIC_IDS, object_table, plot_object_curves, table_markdown, write_tables
from rbpf.tracking import MIN_BOX_SIDE_PX, DetectionBoxes, associate_boxes, jitter_box, run_sequence
from trainers.jobs import build_object, check_settings, config_hash, read_manifest, run_task, write_manifest
from trainers.track import (build_tracker, filter_settings, load_models, min_score, validate_boxes,
                            warn_if_not_consecutive)

log = logging.getLogger(__name__)

__all__ = ["evaluate", "job_config", "job_dir", "track_job", "collect", "main", "EvaluateError"]

ACTIONS = ("all", "track", "collect")
#: Where (re-)initialisation boxes come from: the ``boxes`` group's options for a dataset (``first`` is one video's).
BOX_SOURCES = ("gt", "bop_detections", "csv")
TRACK_COLUMNS = ("scene_id", "im_id", "obj_id", "target", "scored", "score", "R", "t", "time")


class EvaluateError(RuntimeError):
    """A dataset run cannot start (bad config); the message is one line."""


# -- composition ------------------------------------------------------------------------------------------
def _is_id(value) -> bool:
    """An id as Hydra reads it: an int, or digits with leading zeros (``[000048]``, as BOP names its folders)."""
    return (isinstance(value, int) and not isinstance(value, bool)) or (isinstance(value, str) and value.isdigit())


def _validate(cfg: DictConfig) -> None:
    if cfg.action not in ACTIONS:
        raise EvaluateError(f"action must be one of {ACTIONS}, got {cfg.action!r}")
    validate_boxes(cfg.boxes, BOX_SOURCES, EvaluateError)
    values, _ = filter_settings(cfg)
    check_filter_settings(values)  # a bad filter setting fails here (single_frame's too), not after models load
    if cfg.action != "collect":  # collecting reads the jobs' files: a CUDA run is collected on any machine
        try:
            usable_device(values.get("device", "cpu"), "filter.device")
        except ValueError as exc:
            raise EvaluateError(str(exc)) from None
    try:  # the collect step names its BOP results file so: fail now, not after every job
        bop_results_name(cfg.method, cfg.dataset.name, cfg.dataset.split)
    except ValueError as exc:
        raise EvaluateError(f"dataset.name={cfg.dataset.name!r} / method={cfg.method!r}: {exc}") from None
    if not 0 <= int(cfg.shard.index) < int(cfg.shard.count):
        raise EvaluateError(f"need 0 <= shard.index < shard.count, got {cfg.shard.index} of {cfg.shard.count}")
    for key in ("scene_ids", "obj_ids"):
        ids = cfg.dataset.get(key)
        if ids is not None and not (OmegaConf.is_list(ids) and all(_is_id(i) for i in ids)):
            example = f"[{ids}]" if isinstance(ids, int) else {"scene_ids": "[48,49]", "obj_ids": "[1,5]"}[key]
            raise EvaluateError(f"dataset.{key} must be null or a list of ids, e.g. dataset.{key}={example}, got "
                                f"{OmegaConf.to_container(ids) if OmegaConf.is_list(ids) else ids!r}")
    if vsd_enabled(cfg):
        check_settings(((f"evaluation.{k}", cfg.evaluation[k], lambda v: 0 < float(v) < math.inf, "> 0 (metres)")
                        for k in ("vsd_delta", "vsd_tau")), EvaluateError)
    if vsd_enabled(cfg) and not cfg.dataset.load_depth:
        raise EvaluateError(f"evaluation.vsd={cfg.evaluation.vsd} needs depth images: set dataset.load_depth=true "
                            f"(or evaluation.vsd=false)")


def scored_frames(cfg: DictConfig) -> ScoredFrames:
    """The protocol's scored frames: ``protocol.targets`` (test_targets_bop19.json) or ``protocol.keyframes``
    (YCB-Video keyframe.txt), else every annotated frame."""
    return ScoredFrames.from_files(cfg.protocol.targets, cfg.protocol.keyframes)


def list_jobs(cfg: DictConfig, scored: ScoredFrames) -> list[Job]:
    d = cfg.dataset
    jobs = split_jobs(d.root, d.split, scored, d.scene_ids, d.obj_ids)
    if not jobs:
        raise EvaluateError(f"no (scene, object) of {Path(d.root) / d.split} has a frame the protocol scores "
                            f"({scored.kind})")
    return jobs


def job_config(cfg: DictConfig, job: Job) -> DictConfig:
    """The config of one job: the run's config with ``object.obj_id`` and a ``job`` node set, without the keys
    that do not change a job's result (``action``, ``shard``, ``progress`` and the collect-only evaluation
    keys); its hash keys the job's manifest."""
    job_cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    for key in ("action", "shard", "progress"):
        job_cfg.pop(key, None)
    for key in ("symmetric_ids", "curves", "bop_toolkit"):
        job_cfg.evaluation.pop(key, None)
    job_cfg.object.obj_id = job.obj_id
    job_cfg.job = {"scene_id": job.scene_id, "obj_id": job.obj_id, "n_instances": job.n_instances}
    return job_cfg


def job_dir(cfg: DictConfig, job: Job) -> Path:
    return Path(cfg.output.dir) / "jobs" / job.name


def is_finished(run_dir: Path, digest: str) -> bool:
    """A job is finished when its manifest says ``complete`` for this config hash and its outputs exist."""
    m = read_manifest(run_dir)
    return bool(m and m.get("status") == "complete" and m.get("config_hash") == digest
                and (run_dir / "tracks.csv").is_file() and (run_dir / "scores.json").is_file())


def symmetric_ids(cfg: DictConfig) -> list[int]:
    """``evaluation.symmetric_ids``; ``auto``: YCB-Video's five symmetric objects for ``ycbv``, else every
    object whose ``models_info.json`` declares a symmetry."""
    value = cfg.evaluation.symmetric_ids
    if value != "auto":
        return [int(v) for v in (value or [])]
    if str(cfg.dataset.name) == "ycbv":
        return list(YCBV_SYMMETRIC_IDS)
    infos = read_models_info(Path(cfg.dataset.root) / cfg.dataset.eval_models)
    return sorted(i for i, m in infos.items() if m.symmetries_continuous or len(m.symmetries_discrete))


def vsd_enabled(cfg: DictConfig) -> bool:
    value = cfg.evaluation.vsd
    return str(cfg.dataset.name).startswith("tless") if value == "auto" else bool(value)


# -- one job ---------------------------------------------------------------------------------------------
def _candidates(cfg: DictConfig, seq: BopSequence, job: Job) -> dict:
    """``{im_id: [(box, score), ...]}``: every instance's annotated box (visible enough; jittered by
    ``boxes.centre_noise`` / ``scale_noise``) or the detections of ``boxes.file`` (a BOP detections JSON or a
    dataset CSV) scoring at least ``boxes.min_score``."""
    bx = cfg.boxes
    if bx.source in ("bop_detections", "csv"):
        from datamodules.detections import read_bop_detections_all, read_detections_csv_all

        read = read_bop_detections_all if bx.source == "bop_detections" else read_detections_csv_all
        return read(bx.file, job.scene_id, job.obj_id, min_score(bx))
    gt, info = seq.scene_gt, seq.scene_gt_info  # checked as the sequence opened them
    gt_path, info_path = seq.scene_dir / "scene_gt.json", seq.scene_dir / "scene_gt_info.json"
    # the stand-in's jitter (boxes.centre_noise / scale_noise), one generator per job: the same boxes on a rerun
    rng = np.random.default_rng([int(bx.seed), job.scene_id, job.obj_id])
    out = {}
    for im_id in seq.im_ids:
        boxes = []
        for k, (rec, inf) in enumerate(zip(gt[str(im_id)], info[str(im_id)])):
            shift, scale = rng.normal(size=2), rng.normal()  # drawn for every annotation: jitter not tied to visibility
            where = f"image {im_id} instance {k}"
            if int(json_field(rec, "obj_id", gt_path, where, 1)[0]) != job.obj_id \
                    or float(json_field(inf, "visib_fract", info_path, where, 1)[0]) < float(bx.min_visib_fract):
                continue
            box = bop_box_to_xyxy(json_field(inf, f"bbox_{bx.kind}", info_path, where, 4))
            if box is None or min(box[2:] - box[:2]) < MIN_BOX_SIDE_PX:
                continue
            if bx.centre_noise or bx.scale_noise:
                box = jitter_box(box, float(bx.centre_noise) * shift, float(bx.scale_noise) * scale)
            boxes.append((box, 1.0))
        if boxes:
            out[im_id] = boxes
    return out


def track_job(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Track every instance of ``cfg.job.obj_id`` through scene ``cfg.job.scene_id`` and score the protocol's
    frames; writes ``tracks.csv`` and ``scores.json`` into ``run_dir``. Returns the job's summary."""
    from tqdm import tqdm

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    job = Job(int(cfg.job.scene_id), int(cfg.job.obj_id), int(cfg.job.n_instances))
    torch.manual_seed(int(cfg.seed))
    obj = build_object(cfg.object)  # the tracker's model (T-LESS: models_cad)
    d = cfg.dataset
    with_vsd = vsd_enabled(cfg)
    # ADD / ADD-S over every vertex of the evaluation model, as bop_toolkit (its ``models_eval`` when the dataset has one)
    points = model_points(d.root, job.obj_id, models="models_eval" if (Path(d.root) / "models_eval").is_dir()
                          else d.eval_models)
    # the renderable scoring model only where VSD renders it (loading samples points and a hull: not for nothing)
    eval_obj = bop_object(d.root, job.obj_id, models=d.eval_models, missing_texture="uniform") if with_vsd else None
    encoder, codebook = load_models(cfg, obj, str(cfg.filter.device))
    scored = scored_frames(cfg)
    offset = obj.origin_offset
    seq = BopSequence(d.root, d.split, job.scene_id, obj_id=job.obj_id, load_depth=bool(d.load_depth),
                      box=str(cfg.boxes.kind), origin_offset=[float(v) for v in offset] if offset.any() else None)
    warn_if_not_consecutive(seq.im_ids, str(cfg.filter.variant), seq.scene_dir)
    tracks = associate_boxes(_candidates(cfg, seq, job), seq.im_ids, job.n_instances, float(cfg.boxes.min_iou),
                             int(cfg.boxes.max_age))
    renderer_fn = LazyRenderer(128, 128)  # made on first use, shared by every part of the run

    def mesh_pose(R, t):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return pose_to_mesh_frame(T, offset)

    try:
        estimates: list[dict[int, tuple]] = []  # per target: im_id → (R, t, score) in the mesh frame, or None
        times: list[dict[int, float]] = []
        truth: dict[int, tuple] = {}  # scored im_id → (gt poses in the mesh frame, visib, depth, K)
        for k, boxes in enumerate(tracks):
            tracker = build_tracker(cfg, encoder, codebook, obj, job.obj_id, renderer_fn)
            progress = lambda it: tqdm(it, total=len(seq), desc=f"{job.name} target {k}", unit="frame",
                                       disable=not cfg.get("progress", False))
            results = run_sequence(tracker, seq, DetectionBoxes(boxes), job.obj_id, progress=progress)
            est, tim = {}, {}
            for r in results:
                im_id = int(r.frame.im_id)
                rec = r.record
                est[im_id] = None if rec.R is None else (*_split(mesh_pose(rec.R, rec.t)), float(rec.score))
                tim[im_id] = float(r.step_s)
                if k == 0 and scored(job.scene_id, im_id, job.obj_id) and r.frame.objects:
                    gts = [pose_to_mesh_frame(a.pose, offset) for a in r.frame.objects]
                    visib = [1.0 if a.visib_fract is None else float(a.visib_fract) for a in r.frame.objects]
                    truth[im_id] = (gts, visib, r.frame.depth if with_vsd else None, r.frame.intrinsics)
            estimates.append(est)
            times.append(tim)
        scores = _score(job, truth, estimates, eval_obj, points, with_vsd, cfg, renderer_fn, obj.symmetry)
        _write_tracks(run_dir / "tracks.csv", job, seq.im_ids, estimates, times, scored)
        write_json(run_dir / "scores.json", json_safe(scores))
    finally:
        renderer_fn.close()
    finite = [s["add"] for s in scores if math.isfinite(s["add"])]
    return {"job": job.name, "n_targets": len(tracks), "n_frames": len(seq), "n_scored_instances": len(scores),
            "n_scored_with_estimate": len(finite)}


def _split(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, :3], T[:3, 3]


def _score(job: Job, truth: dict, estimates: list, eval_obj, points: np.ndarray, with_vsd: bool, cfg: DictConfig,
           renderer_fn, symmetry=None) -> list[dict]:
    """One row per scored ground-truth instance: ADD / ADD-S over the model's vertices ``points`` and the rotation
    error in degrees, minimised over the object's ``symmetry`` (:func:`rbpf.metrics.rotation_error_sym`; inf
    without an estimate), VSD error against ``eval_obj``'s rendered depth (1 without; ``eval_obj`` None without
    VSD), over distance images as sixd_toolkit builds them."""
    rows = []
    for im_id in sorted(truth):
        gts, visib, depth, K = truth[im_id]
        per_target = [e.get(im_id) for e in estimates]
        match = match_instances(per_target, gts, points)
        if with_vsd:
            if depth is None:
                raise EvaluateError("evaluation.vsd needs depth images (dataset.load_depth=true)")
            vsd = _vsd_matched(per_target, gts, visib, depth, K, eval_obj, renderer_fn, cfg)
        for g, (pose, v) in enumerate(zip(gts, visib)):
            i = match[g]
            row = {"scene_id": job.scene_id, "im_id": im_id, "obj_id": job.obj_id, "instance": g, "target": i,
                   "visib_fract": v, "add": float("inf"), "adds": float("inf"), "rot_err_deg": float("inf"),
                   "vsd": None}
            if i is not None:
                R, t, _ = per_target[i]
                row["add"] = float(add(points, R, t, pose[:3, :3], pose[:3, 3]))
                row["adds"] = float(adds(points, R, t, pose[:3, :3], pose[:3, 3]))
                row["rot_err_deg"] = math.degrees(rotation_error_sym(R, pose[:3, :3], symmetry))
            if with_vsd:
                row["vsd"] = float(vsd[g])
            rows.append(row)
    return rows


def _vsd_matched(per_target: list, gts: list, visib: list, depth: np.ndarray, K, eval_obj, renderer_fn,
                 cfg: DictConfig) -> np.ndarray:
    """Per instance its VSD error, the estimates matched to the instances on the VSD error itself as
    sixd_toolkit matches them (:func:`rbpf.evaluation.match_below_threshold`: below the recall's 0.3, instances at
    least 10 % visible), not on the ADD-S match of the other metrics."""
    ests = [e for e in per_target if e is not None]
    if not ests:
        return np.ones(len(gts))

    rendered = {}

    def render_depth(T):  # each instance's depth is rendered once, not once per estimate
        key = np.asarray(T, np.float64).tobytes()
        if key not in rendered:
            rendered[key] = renderer_fn().render([(eval_obj, T)], K, depth_only=True).depth
        return rendered[key]

    errors = np.array([vsd_errors([FrameRecord(0, R, t)] * len(gts), np.asarray(gts), [depth] * len(gts),
                                  render_depth, float(cfg.evaluation.vsd_delta), float(cfg.evaluation.vsd_tau),
                                  intrinsics=K) for R, t, _ in ests])
    valid = [v is None or float(v) >= VSD_MIN_VISIB for v in visib]
    return match_below_threshold(errors, [float(e[2]) for e in ests], VSD_CORRECT, valid)[1]


def _write_tracks(path: Path, job: Job, im_ids, estimates: list, times: list, scored: ScoredFrames) -> None:
    """Every frame of every target: the estimate in the dataset mesh's frame (empty R / t without one) and the
    target's step time."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(TRACK_COLUMNS)
        for k, (est, tim) in enumerate(zip(estimates, times)):
            for im_id in im_ids:
                e = est.get(im_id)
                R = "" if e is None else " ".join(f"{v:.8f}" for v in np.asarray(e[0]).reshape(-1))
                t = "" if e is None else " ".join(f"{v:.6f}" for v in np.asarray(e[1]).reshape(-1))
                w.writerow([job.scene_id, im_id, job.obj_id, k, int(scored(job.scene_id, im_id, job.obj_id)),
                            "" if e is None else f"{e[2]:.6f}", R, t, f"{tim.get(im_id, 0.0):.6f}"])


def _read_tracks(path: Path) -> list[dict]:
    rows = []
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            rows.append({"scene_id": int(r["scene_id"]), "im_id": int(r["im_id"]), "obj_id": int(r["obj_id"]),
                         "target": int(r["target"]), "scored": r["scored"] == "1",
                         "score": float(r["score"]) if r["score"] else 0.0, "time": float(r["time"]),
                         "R": np.array(r["R"].split(), dtype=np.float64).reshape(3, 3) if r["R"] else None,
                         "t": np.array(r["t"].split(), dtype=np.float64) if r["t"] else None})
    return rows


# -- the run ---------------------------------------------------------------------------------------------
def run_jobs(cfg: DictConfig, jobs: list[Job]) -> dict[str, str]:
    """Run this shard's jobs one after the other; a finished job (complete manifest, same config hash) is
    skipped. Returns ``{job name: "skipped" | "complete" | "failed"}``."""
    status = {}
    mine = [j for i, j in enumerate(jobs) if i % int(cfg.shard.count) == int(cfg.shard.index)]
    for n, job in enumerate(mine, start=1):
        job_cfg = job_config(cfg, job)
        out = job_dir(cfg, job)
        if is_finished(out, config_hash(job_cfg)):
            log.info("[%d/%d] %s: finished before, skipped", n, len(mine), job.name)
            status[job.name] = "skipped"
            continue
        log.info("[%d/%d] %s: %d target(s)", n, len(mine), job.name, job.n_instances)
        _, result = run_task(f"evaluate {job.name}", track_job, job_cfg, out, multirun=True)
        status[job.name] = "failed" if result is None else "complete"
    return status


def collect(cfg: DictConfig, jobs: list[Job], scored: ScoredFrames) -> dict:
    """Merge every job into the dataset's BOP CSV and the tables; a job that is not complete (failed, killed,
    never run, or run with another config) is listed and its scored instances count as failures."""
    out = Path(cfg.output.dir)
    rows, scores, failed = [], [], []
    d = cfg.dataset
    for job in jobs:
        run_dir = job_dir(cfg, job)
        if is_finished(run_dir, config_hash(job_config(cfg, job))):
            rows += _read_tracks(run_dir / "tracks.csv")
            scores += json.loads((run_dir / "scores.json").read_text())
            continue
        m = read_manifest(run_dir)
        error = "not run" if m is None else m.get("error") or ("run with another config" if m.get("status") ==
                                                               "complete" else f"did not finish ({m.get('status')})")
        failed.append({"scene_id": job.scene_id, "obj_id": job.obj_id, "job": job.name, "error": error})
        for im_id, _, visib in scene_instances(d.root, d.split, job.scene_id).get(job.obj_id, []):
            if scored(job.scene_id, im_id, job.obj_id):
                scores.append({"scene_id": job.scene_id, "im_id": im_id, "obj_id": job.obj_id, "visib_fract": visib,
                               "add": None, "adds": None, "rot_err_deg": None,
                               "vsd": 1.0 if vsd_enabled(cfg) else None, "failed": True})
    for s in scores:  # None in JSON is a missing estimate (inf); a job scored before rot_err_deg existed has none
        for k in ("add", "adds", "rot_err_deg"):
            if k in s:
                s[k] = float("inf") if s[k] is None else float(s[k])
    # the scored images' estimates; their time sums every target tracked in the image, scored or not
    scored_images = {(r["scene_id"], r["im_id"]) for r in rows if r["scored"]}
    rows = [r if r["scored"] else dict(r, R=None) for r in rows if (r["scene_id"], r["im_id"]) in scored_images]
    csv_path = write_dataset_csv(out / bop_results_name(cfg.method, d.name, d.split), rows)
    n_estimates = check_bop_results_csv(csv_path)
    names = {job.obj_id: f"{d.name}_obj_{job.obj_id}" for job in jobs}
    table = object_table(scores, symmetric_ids(cfg), names, failed)
    title = f"{cfg.method} on {d.name} {d.split} ({scored.kind}, preset {cfg.preset_name})"
    paths = write_tables(table, out, "tables", title)
    if cfg.evaluation.curves and scores:
        plot_object_curves(scores, out, "tables", names)
    summary = {"csv": str(csv_path), "n_estimates": n_estimates, "tables": str(paths["md"]),
               "n_jobs": len(jobs), "n_failed": len(failed), "all": table["all"]}
    if cfg.evaluation.bop_toolkit:
        summary["bop_toolkit"] = run_bop_toolkit(csv_path, Path(d.root).parent, out / "bop_toolkit",
                                                 cfg.protocol.targets)
    log.info("tables\n%s", table_markdown(table, title))
    return summary


def run_bop_toolkit(csv_path: Path, datasets_path: Path, eval_path: Path, targets) -> str:
    """bop_toolkit's ``scripts/eval_bop19_pose.py`` on the CSV (optional: ``pip install
    git+https://github.com/thodan/bop_toolkit``; it reads ``BOP_PATH`` for the datasets). Returns where its
    scores went, or why it did not run."""
    import importlib.util
    import os
    import subprocess

    spec = importlib.util.find_spec("bop_toolkit_lib")
    if spec is None:
        return "skipped: bop_toolkit_lib is not importable (pip install git+https://github.com/thodan/bop_toolkit)"
    script = Path(spec.origin).parents[1] / "scripts" / "eval_bop19_pose.py"
    if not script.is_file():
        return f"skipped: {script} not found (install bop_toolkit from a git checkout, editable)"
    eval_path.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(script), f"--result_filenames={csv_path.name}", f"--results_path={csv_path.parent}",
           f"--eval_path={eval_path}"]
    if targets:
        cmd.append(f"--targets_filename={Path(targets).name}")
    env = dict(os.environ, BOP_PATH=str(datasets_path))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    (eval_path / "log.txt").write_text(proc.stdout + proc.stderr)
    return f"exit {proc.returncode}: {eval_path}"


def evaluate(cfg: DictConfig, run_dir: str | Path) -> dict:
    """``action``: ``track`` the jobs not finished yet, ``collect`` them into the CSV and tables, or ``all``."""
    _validate(cfg)
    scored = scored_frames(cfg)
    jobs = list_jobs(cfg, scored)
    result: dict = {"n_jobs": len(jobs), "protocol": scored.kind}
    if cfg.action in ("all", "track"):
        status = run_jobs(cfg, jobs)
        result["jobs"] = status
        result["n_failed"] = sum(s == "failed" for s in status.values())
    if cfg.action in ("all", "collect"):
        result.update(collect(cfg, jobs, scored))
    write_json(Path(run_dir) / "summary.json", json_safe(result))
    return result




@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    code, result = run_task("evaluate", evaluate, cfg, hc.runtime.output_dir, hc.mode == RunMode.MULTIRUN)
    if code:
        sys.exit(code)
    if result and result.get("n_failed"):
        print(f"evaluate: {result['n_failed']} of {result['n_jobs']} jobs failed or did not run (listed in the "
              f"tables; see their run.json under {Path(cfg.output.dir) / 'jobs'})", file=sys.stderr)
        if hc.mode != RunMode.MULTIRUN:
            sys.exit(1)
        # a sweep of shards goes on; this shard's manifest says failed, so FailedJobsExit ends the sweep with 1
        write_manifest(hc.runtime.output_dir, "failed", config_hash(cfg), error=f"{result['n_failed']} jobs failed")


if __name__ == "__main__":
    main()
