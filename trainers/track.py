"""Hydra entry point: track one object through one sequence with one filter variant, evaluate, write results.

    python -m trainers.track filter=<rgb|rgbd|plusplus|gt_box|single_frame> object=default preset=cpu \\
        data=<synthetic|synthetic_easy|synthetic_hard|ycbv|tless|ycb_video> [key=value ...]
    python -m trainers.track -m experiment=ablate_particles [hydra/launcher=joblib]

Flow: the object (``conf/object``), the encoder + codebook of ``paths.models`` (``trainers.train``), the
sequence (synthetic ones are rendered once into ``paths.sequences/<object>/<hash>/`` and re-used), the filter
(``conf/filter`` + ``conf/preset/track``), every frame tracked with re-initialisation from the next frame's
box after a failure. Boxes come from the dataset's annotated 2D box (a detector stand-in, see ``boxes`` in
``conf/track.yaml``); ground-truth poses are used only for evaluation (and by the benchmark-only
``plusplus`` source ``noisy_gt``).

The run folder gets ``estimates.csv`` (BOP results: ``scene_id,im_id,obj_id,score,R,t,time``; R row-major,
t in mm), ``metrics.json``, ``diagnostics.csv`` (per frame), ``distances.npz`` (per-frame ADD / ADD-S),
``auc_add.png`` / ``auc_adds.png`` / ``coverage.png`` / ``rotation_distribution.png`` and, with
``output.save_overlay=true``, ``overlay.gif``. A failed job of a multirun writes ``status.json``
(``{"status": "failed", "error": ...}``) and lets the sweep continue; a failed single run exits with 1.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from datamodules.bop import BopSequence
from datamodules.synthetic import SequenceConfig, generate_sequence
from rbpf import viz
from rbpf.autoencoder import load_autoencoder
from rbpf.camera import roi_boxes
from rbpf.codebook import Codebook, CodebookMismatchError, codebook_key, codebook_spread, collapse_warning
from rbpf.evaluation import CoverageSpec, FrameRecord, evaluate_sequence, frame_coverage, vsd_errors
from rbpf.filter import FilterConfig, MeshDepthRenderer, NoisyGroundTruthSource, PoseRBPF, SingleFrameSource
from rbpf.filter.estimate import rotation_summary
from rbpf.filter.single_frame import SingleFrameEstimator
from rbpf.filter.sources import box_roi, box_translation
from rbpf.objects import load_object
from rbpf.rotations import egocentric_to_allocentric

log = logging.getLogger(__name__)

__all__ = ["track", "run_job", "main", "load_models", "open_sequence", "synthetic_scene", "stand_in_box",
           "build_tracker", "write_estimates", "read_estimates", "STAGES"]

#: Per-stage timings written to diagnostics.csv (milliseconds).
STAGES = ("crop", "encode", "match", "likelihood", "blur", "motion", "resample", "estimate", "depth_render",
          "depth_likelihood")
_SOURCE_KINDS = ("noisy_gt", "single_frame")


class TrackError(RuntimeError):
    """A tracking run cannot start (missing models, bad config); the message is one line."""


# -- inputs ---------------------------------------------------------------------------------------------
def load_models(cfg: DictConfig, obj, device="cpu"):
    """The encoder and codebook of ``paths.models``; the codebook must have been built with this encoder for
    this mesh (its provenance key).

    Raises:
        TrackError: a file is missing (the message names the training command) or the codebook mismatches.
    """
    models = Path(cfg.paths.models)
    enc_path, book_path = models / "encoder.pt", models / "codebook.pt"
    for path in (enc_path, book_path):
        if not path.is_file():
            raise TrackError(f"missing {path}: train the encoder and its codebook first with "
                             f"`python -m trainers.train object={cfg.object.name} preset={cfg.preset_name}`"
                             f" (or set paths.models)")
    encoder = load_autoencoder(enc_path, device)
    book = Codebook.load(book_path)
    if book.view.size != encoder.hparams()["input_size"]:
        raise TrackError(f"{book_path}: codebook view is {book.view.size}² but the encoder takes "
                         f"{encoder.hparams()['input_size']}²")
    if book.key != codebook_key(obj, book.view, book.grid, encoder):
        raise CodebookMismatchError(f"{book_path} was not built with {enc_path} for object {obj.name!r} "
                                    f"(provenance key differs); rebuild it with python -m trainers.codebook")
    spread = book.meta.get("spread") or codebook_spread(book.codes)
    warning = collapse_warning(spread, f"{obj.name} ({book_path})")
    if warning:
        log.warning(warning)
    return encoder, book


def sequence_config(cfg: DictConfig) -> SequenceConfig:
    """``cfg.data`` (a synthetic preset) as a :class:`SequenceConfig`."""
    return SequenceConfig.from_mapping(OmegaConf.to_container(cfg.data, resolve=True))


def synthetic_scene(config: SequenceConfig, obj, root: str | Path, renderer=None) -> Path:
    """The scene folder of ``config`` rendered with ``obj``, from the cache ``<root>/<object>/<hash>/`` or
    rendered there first (the hash covers the sequence config and the mesh digest). Concurrent jobs render
    into private temporary folders and the first rename wins.

    Returns: ``<root>/<object>/<hash>/test/000000`` (open with :meth:`BopSequence.from_scene_dir`).
    """
    blob = json.dumps(asdict(config), sort_keys=True) + obj.digest
    digest = hashlib.sha256(blob.encode()).hexdigest()[:12]
    final = Path(root) / obj.name / digest
    scene = final / "test" / "000000"
    if (scene / "sequence_config.json").is_file():
        return scene
    tmp = final.parent / f".{digest}.tmp-{os.getpid()}"
    generate_sequence(tmp, [obj], config, renderer=renderer)
    try:
        tmp.rename(final)
    except OSError:  # another job finished first
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return scene


def open_sequence(cfg: DictConfig, obj, renderer=None):
    """The sequence of ``cfg.data`` and the object id to track in it.

    Returns: ``(sequence, obj_id, scene_id)``; ``sequence[i]`` is a :class:`rbpf.frame.Frame`.
    """
    data = OmegaConf.to_container(cfg.data, resolve=True)
    target = data.get("_target_", "")
    if target.endswith("SequenceConfig"):
        scene = synthetic_scene(sequence_config(cfg), obj, cfg.paths.sequences, renderer)
        seq = BopSequence.from_scene_dir(scene, obj_id=1, box=cfg.boxes.kind)
        obj_id = 1 if cfg.track.obj_id is None else int(cfg.track.obj_id)
        return seq, obj_id, seq.scene_id
    obj_id = int(cfg.track.obj_id if cfg.track.obj_id is not None else data["obj_id"])
    kwargs = {"obj_id": obj_id}
    if target.endswith("BopSequence"):
        kwargs["box"] = cfg.boxes.kind
    seq = hydra.utils.instantiate(cfg.data, **kwargs)
    return seq, obj_id, int(getattr(seq, "scene_id", 0) or 0)


def stand_in_box(annotation, boxes_cfg, rng: np.random.Generator) -> np.ndarray | None:
    """Detector stand-in: the annotated 2D box, None when the object is missing or less visible than
    ``min_visib_fract``, else jittered (centre shift ``centre_noise`` · side, size × (1 + ``scale_noise`` ·
    N(0, 1))). The generator is drawn from every frame, so the noise does not depend on visibility.

    Shape: → (4,) ``(x0, y0, x1, y1)`` or None
    """
    shift, scale = rng.normal(size=2), rng.normal()
    if annotation is None or annotation.box is None:
        return None
    if annotation.visib_fract is not None and annotation.visib_fract < boxes_cfg.min_visib_fract:
        return None
    box = np.asarray(annotation.box, dtype=np.float64)
    centre, size = 0.5 * (box[:2] + box[2:]), box[2:] - box[:2]
    centre = centre + float(boxes_cfg.centre_noise) * size * shift
    size = size * max(1.0 + float(boxes_cfg.scale_noise) * scale, 0.2)
    return np.concatenate((centre - 0.5 * size, centre + 0.5 * size))


def filter_settings(cfg: DictConfig) -> tuple[dict, dict | None]:
    """``cfg.filter`` split into the :class:`FilterConfig` keys and the PoseRBPF++ ``source`` node."""
    values = OmegaConf.to_container(cfg.filter, resolve=True)
    source = values.pop("source", None)
    return values, source


def build_tracker(cfg: DictConfig, encoder, codebook, obj, obj_id: int, renderer_fn):
    """The tracker of ``cfg.filter.variant``: :class:`PoseRBPF` or :class:`SingleFrameEstimator`.

    Args:
        obj_id: the tracked object's id in the dataset (for the ``noisy_gt`` pose source).
        renderer_fn: returns the shared :class:`rbpf.render.Renderer` (created on first use).
    """
    values, source = filter_settings(cfg)
    if values["variant"] == "single_frame":
        return SingleFrameEstimator(encoder, codebook, values["similarity_sigma"], values["lost_threshold"],
                                    values["box_fill"], values["bf16_encoder"], values["device"])
    config = FilterConfig.from_dict(values)
    depth_renderer = MeshDepthRenderer(renderer_fn(), obj) if config.variant == "rgbd" else None
    pose_source = None
    if config.variant == "plusplus":
        if source is None or source.get("kind") not in _SOURCE_KINDS:
            raise TrackError(f"filter.source.kind must be one of {_SOURCE_KINDS} for variant plusplus, "
                             f"got {None if source is None else source.get('kind')!r}")
        if source["kind"] == "noisy_gt":
            pose_source = NoisyGroundTruthSource(obj_id, source["rotation_noise_deg"], source["translation_noise"],
                                                 source["dropout"], source["seed"])
        else:
            pose_source = SingleFrameSource(encoder, codebook, config.box_fill, config.bf16_encoder, config.device)
    return PoseRBPF(config, encoder, codebook, depth_renderer=depth_renderer, pose_source=pose_source)


# -- outputs --------------------------------------------------------------------------------------------
def write_estimates(path: str | Path, records, scene_id: int, obj_id: int) -> Path:
    """BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time``, R row-major 9 values and t (mm) 3 values,
    space-separated; frames without an estimate are left out (as BOP expects)."""
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene_id", "im_id", "obj_id", "score", "R", "t", "time"])
        for r in records:
            if r.R is None:
                continue
            R = " ".join(f"{v:.8f}" for v in np.asarray(r.R, dtype=np.float64).reshape(-1))
            t = " ".join(f"{v:.4f}" for v in np.asarray(r.t, dtype=np.float64).reshape(-1) * 1000.0)
            w.writerow([scene_id, r.im_id, obj_id, f"{r.score:.6f}", R, t, f"{r.time_s:.6f}"])
    return path


def read_estimates(path: str | Path) -> list[dict]:
    """Parse a BOP results CSV back (R as (3, 3), t in metres). Shape: → rows with R (3, 3), t (3,)"""
    rows = []
    with Path(path).open(newline="") as f:
        for row in csv.DictReader(f):
            rows.append({"scene_id": int(row["scene_id"]), "im_id": int(row["im_id"]), "obj_id": int(row["obj_id"]),
                         "score": float(row["score"]), "time": float(row["time"]),
                         "R": np.array(row["R"].split(), dtype=np.float64).reshape(3, 3),
                         "t": np.array(row["t"].split(), dtype=np.float64) / 1000.0})
    return rows


def _write_diagnostics(path: Path, rows: list[dict]) -> None:
    keys = ["frame", "im_id", "has_box", "has_estimate", "ess", "max_similarity", "entropy", "unique", "lost",
            "reinit", "visib_fract", "step_ms"] + [f"{s}_ms" for s in STAGES]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)


def _json_safe(value):
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# -- the run --------------------------------------------------------------------------------------------
def _summary(tracker) -> torch.Tensor | None:
    if isinstance(tracker, SingleFrameEstimator):
        return tracker.distribution
    return None if tracker.state is None else rotation_summary(tracker.state.unique)


def _particle_boxes(tracker, frame, box) -> np.ndarray | None:
    if isinstance(tracker, SingleFrameEstimator):
        return None if box is None else box_roi(torch.as_tensor(box, dtype=torch.float32), tracker.fill).numpy()
    if tracker.state is None:
        return None
    view = tracker.view
    K = frame.intrinsics.tensor(torch.float32, tracker.device)
    return roi_boxes(tracker.state.translations, K, view.z0, view.size, view.focal).cpu().numpy()


def _step(tracker, variant: str, frame, box):
    """One frame; returns the estimate or None (no box to start from / to read the translation from)."""
    if isinstance(tracker, SingleFrameEstimator):
        return tracker.step(frame, box)
    if tracker.state is None or tracker.lost or variant in ("gt_box", "plusplus"):
        if box is None and (tracker.state is None or variant == "gt_box"):
            return None
        return tracker.step(frame, box)
    return tracker.step(frame)


def track(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Track the configured sequence, evaluate it and write every output into ``run_dir``.

    Returns:
        the ``metrics.json`` content: evaluation metrics, ``coverage`` curves, ``variant``, ``num_particles``,
        ``encoder`` (path and training step), ``object``, ``sequence``, ``n_frames_tracked``.
    """
    from tqdm import tqdm

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(int(cfg.seed))
    obj = load_object(OmegaConf.to_container(cfg.object, resolve=True))
    variant = str(cfg.filter.variant)
    device = str(cfg.filter.device)
    encoder, codebook = load_models(cfg, obj, device)
    renderer = None

    def renderer_fn():
        nonlocal renderer
        if renderer is None:
            from rbpf.render import Renderer

            renderer = Renderer(128, 128)
        return renderer

    try:
        needs_render = "SequenceConfig" in str(cfg.data.get("_target_", ""))
        seq, obj_id, scene_id = open_sequence(cfg, obj, renderer_fn() if needs_render else None)
        tracker = build_tracker(cfg, encoder, codebook, obj, obj_id, renderer_fn)
        n = len(seq) if cfg.track.max_frames is None else min(len(seq), int(cfg.track.max_frames))
        if n == 0:
            raise TrackError(f"the sequence {cfg.data.get('_target_')} has no frames")
        rng = np.random.default_rng(int(cfg.boxes.seed))
        spec = CoverageSpec(baseline_sigma_deg=float(cfg.evaluation.baseline_sigma_deg))
        dist_frame = n // 2 if cfg.evaluation.distribution_frame is None else int(cfg.evaluation.distribution_frame)
        records, gt, visib, views, diag_rows, overlay = [], [], [], [], [], []
        snapshot = None
        for i in tqdm(range(n), desc=f"track {obj.name} {variant}", unit="frame", disable=not cfg.track.progress):
            frame = seq[i]
            ann = frame.annotation(obj_id)
            box = stand_in_box(ann, cfg.boxes, rng)
            t0 = time.perf_counter()
            est = _step(tracker, variant, frame, box)
            step_s = time.perf_counter() - t0
            d = {} if est is None else est.diagnostics
            rec = FrameRecord(frame.im_id, None, None, time_s=step_s, lost=bool(tracker.lost),
                              reinit=bool(d.get("initialized", False)) and not isinstance(tracker, SingleFrameEstimator))
            if est is not None:
                rec.R, rec.t = est.R.double().cpu().numpy(), est.t.double().cpu().numpy()
                rec.score = float(d["max_similarity"])
            summary = _summary(tracker) if est is not None else None
            if ann is not None and est is not None and cfg.evaluation.coverage and summary is not None:
                rec.coverage, rec.baseline_coverage = frame_coverage(summary, codebook.grid, ann.pose[:3, :3],
                                                                     rec.t, rec.R, spec)
            if i == dist_frame and summary is not None and ann is not None:
                snapshot = (summary.detach().float().cpu(), ann.pose, rec.t)
            diag_rows.append({"frame": i, "im_id": frame.im_id, "has_box": box is not None,
                              "has_estimate": est is not None, "ess": d.get("ess", ""),
                              "max_similarity": d.get("max_similarity", ""), "entropy": d.get("entropy", ""),
                              "unique": d.get("unique", ""), "lost": rec.lost, "reinit": rec.reinit,
                              "visib_fract": "" if ann is None or ann.visib_fract is None else ann.visib_fract,
                              "step_ms": round(1e3 * step_s, 3),
                              **{f"{k}_ms": round(1e3 * v, 3) for k, v in d.get("timings", {}).items() if k in STAGES}})
            if ann is not None:
                records.append(rec)
                gt.append(ann.pose)
                visib.append(1.0 if ann.visib_fract is None else ann.visib_fract)
                views.append((frame.depth, frame.intrinsics) if cfg.evaluation.vsd else None)
            if cfg.output.save_overlay and i % int(cfg.output.overlay_every) == 0:
                overlay.append(_overlay(frame, ann, box, tracker, rec, obj, renderer_fn(), i))
        if not records:
            raise TrackError(f"object {obj_id} is not annotated in any of the {n} tracked frames")
        evaluation = _evaluate(cfg, records, np.stack(gt), visib, views, obj, renderer_fn, spec)
        metrics = dict(evaluation.metrics)
        boxed = [r for r, v in zip(records, visib) if v >= float(cfg.boxes.min_visib_fract)]
        metrics["lost_visible_share"] = float(np.mean([r.lost for r in boxed])) if boxed else None
        metrics.update({
            "variant": variant, "num_particles": None if variant == "single_frame" else int(cfg.filter.num_particles),
            "object": obj.name, "preset": cfg.preset_name, "n_frames_tracked": n,
            "encoder": {"path": str(Path(cfg.paths.models) / "encoder.pt"),
                        "global_step": encoder.extra.get("global_step"),
                        "input_size": encoder.hparams()["input_size"], "grid_step_deg": codebook.grid.step_deg,
                        "codebook_key": codebook.key[:16]},
            "sequence": str(getattr(seq, "scene_dir", cfg.data.get("_target_"))),
            "coverage": evaluation.coverage,
        })
        write_estimates(run_dir / "estimates.csv", records, scene_id, obj_id)
        _write_diagnostics(run_dir / "diagnostics.csv", diag_rows)
        np.savez(run_dir / "distances.npz", add=evaluation.add, adds=evaluation.adds,
                 im_id=np.array([r.im_id for r in records]), lost=np.array([r.lost for r in records]),
                 diameter=obj.diameter)
        if cfg.output.plots:
            _plots(run_dir, variant, evaluation, snapshot, codebook)
        if overlay:
            viz.write_animation(overlay, run_dir / "overlay.gif", fps=float(cfg.output.overlay_fps))
        (run_dir / "metrics.json").write_text(json.dumps(_json_safe(metrics), indent=2))
        return metrics
    finally:
        if renderer is not None:
            renderer.close()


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
                                     float(cfg.evaluation.vsd_tau))[0])
        vsd = np.asarray(errors)
    return evaluate_sequence(records, gt, obj.points, obj.diameter, visib_fract=visib, vsd=vsd, spec=spec)


def _overlay(frame, ann, box, tracker, rec, obj, renderer, i: int) -> np.ndarray:
    render = None
    if rec.R is not None:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rec.R, rec.t
        out = renderer.render([(obj, T)], frame.intrinsics)
        render = (out.color, out.depth)
    text = f"#{i} sim {rec.score:.2f}" + (" LOST" if rec.lost else "") + (" reinit" if rec.reinit else "")
    return viz.tracking_overlay(frame.image, gt_box=None if ann is None else ann.box,
                                particle_boxes=_particle_boxes(tracker, frame, box), render=render, text=text)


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
def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def run_job(cfg: DictConfig, run_dir: str | Path, multirun: bool) -> int:
    """:func:`track` with the failure policy: in a multirun a failure writes ``status.json`` and returns 0
    (the sweep goes on); otherwise the one-line error goes to stderr and 1 is returned."""
    run_dir = Path(run_dir)
    try:
        metrics = track(cfg, run_dir)
    except Exception as exc:  # every failure of a job, reported in one line
        message = _one_line(exc)
        if multirun:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "status.json").write_text(json.dumps({"status": "failed", "error": message}))
            print(f"track: job failed ({message}); wrote {run_dir / 'status.json'}", file=sys.stderr)
            return 0
        print(f"track: {message}", file=sys.stderr)
        return 1
    keys = ("add_auc", "adds_auc", "add_acc_10", "rot_err_deg", "trans_err_cm", "n_lost", "reinit_count", "fps")
    print(json.dumps({k: metrics.get(k) for k in keys} | {"run_dir": str(run_dir)}, indent=2))
    return 0


@hydra.main(config_path="../conf", config_name="track", version_base="1.3")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    code = run_job(cfg, hc.runtime.output_dir, hc.mode == RunMode.MULTIRUN)
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
