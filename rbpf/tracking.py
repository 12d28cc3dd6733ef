"""The tracking loop of the library: one protocol every tracker implements, one loop over a sequence that takes
its boxes from a box source, and everything recorded while tracking as callbacks. The entry points
(``trainers.track``, the demo, a dataset runner, a video) compose these; nothing here reads a config.

    from rbpf.tracking import run_sequence, StandInBoxes, DiagnosticsRecorder
    diag = DiagnosticsRecorder()
    results = run_sequence(tracker, sequence, StandInBoxes(), obj_id=1, callbacks=[diag])
    diag.write("diagnostics.csv")

Convention:
    A box is ``(x0, y0, x1, y1)`` pixels (edge to edge) or None (no detection this frame). A tracker returns
    None when it has nothing to report (no box to start from). Ground truth (the frame's annotations) reaches
    only box sources that are detector stand-ins and the recorders that evaluate; never the tracker.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from rbpf.camera import box_iou
from rbpf.evaluation import CoverageSpec, FrameRecord, frame_coverage
from rbpf.filter.estimate import Estimate
from rbpf.frame import Frame, ObjectAnnotation
from rbpf.io import atomic_path
from rbpf.objects import pose_to_mesh_frame
from rbpf.rotations import matrix_to_quaternion

__all__ = ["STAGES", "Tracker", "BoxSource", "StandInBoxes", "FirstFrameBox", "DetectionBoxes", "jitter_box", "box_iou", "associate_boxes", "FrameResult", "Callback", "run_sequence",
           "DiagnosticsRecorder", "EvaluationRecorder", "DistributionSnapshot", "OverlayRecorder"]

#: Per-stage timings a tracker may report in ``Estimate.diagnostics["timings"]`` (seconds), in table order.
STAGES = ("crop", "encode", "match", "likelihood", "blur", "motion", "resample", "estimate", "depth_render",
          "depth_likelihood", "box_likelihood", "redetect")


@runtime_checkable
class Tracker(Protocol):
    """What :func:`run_sequence` drives: :class:`rbpf.filter.PoseRBPF` and
    :class:`rbpf.filter.single_frame.SingleFrameEstimator`.

    ``step(frame, box)`` decides itself what the box is for (starting, re-starting after a failure, a
    box-driven variant) and returns None when it has nothing to report; ``lost`` is the failure flag of the
    last step; ``temporal`` says whether an ``initialized`` estimate means a (re-)start of a temporal state.
    """

    lost: bool
    temporal: bool

    def step(self, frame: Frame, box) -> Estimate | None: ...

    def rotation_summary(self) -> Tensor | None: ...

    def particle_boxes(self, frame: Frame, box) -> np.ndarray | None: ...


#: ``(frame, annotation of the target or None) → box or None``.
BoxSource = Callable[[Frame, ObjectAnnotation | None], np.ndarray | None]


#: Boxes smaller than this (pixels, either side) count as undetected: a 1-px box would start the filter tens of
#: metres away.
MIN_BOX_SIDE_PX = 4.0


class StandInBoxes:
    """Detector stand-in: the annotated 2D box, None when the object is missing or less visible than
    ``min_visib_fract``, else jittered (centre shift ``centre_noise`` · side, size × (1 + ``scale_noise`` ·
    N(0, 1))); a box under ``min_side_px`` on either side also counts as undetected. The generator is drawn from every frame, so the noise does not depend on visibility.

    Args:
        min_visib_fract: visible fraction below which the object counts as undetected.
        centre_noise, scale_noise: box jitter (shares of the box side).
        seed: seed of the jitter.

    Shape: call → (4,) ``(x0, y0, x1, y1)`` or None
    """

    def __init__(self, min_visib_fract: float = 0.1, centre_noise: float = 0.0, scale_noise: float = 0.0,
                 seed: int = 0, min_side_px: float = MIN_BOX_SIDE_PX) -> None:
        if not 0.0 <= float(min_visib_fract) <= 1.0:
            raise ValueError(f"boxes.min_visib_fract must be a visible fraction in [0, 1], got {min_visib_fract}")
        if float(centre_noise) < 0 or float(scale_noise) < 0:
            raise ValueError(f"boxes.centre_noise and boxes.scale_noise must be >= 0, got {centre_noise}, {scale_noise}")
        self.min_visib_fract, self.centre_noise, self.scale_noise = float(min_visib_fract), float(centre_noise), float(scale_noise)
        self.min_side = float(min_side_px)
        self.rng = np.random.default_rng(int(seed))

    def __call__(self, frame: Frame, annotation: ObjectAnnotation | None) -> np.ndarray | None:
        shift, scale = self.rng.normal(size=2), self.rng.normal()
        if annotation is None or annotation.box is None:
            return None
        if annotation.visib_fract is not None and annotation.visib_fract < self.min_visib_fract:
            return None
        box = np.asarray(annotation.box, dtype=np.float64)
        if (box[2:] - box[:2]).min() < self.min_side:  # a box of a few pixels gives no depth or rotation to start from
            return None
        return jitter_box(box, self.centre_noise * shift, self.scale_noise * scale)


def jitter_box(box, shift, scale: float) -> np.ndarray:
    """The box with its centre moved by ``shift`` (per axis, shares of the box side) and its size times
    ``1 + scale`` (at least 0.2): the detector stand-in's noise, drawn by the caller.

    Shape: box (4,) ``(x0, y0, x1, y1)``; shift (2,) → (4,)
    """
    box = np.asarray(box, dtype=np.float64)
    centre, size = 0.5 * (box[:2] + box[2:]), box[2:] - box[:2]
    centre = centre + size * np.asarray(shift, dtype=np.float64)
    size = size * max(1.0 + float(scale), 0.2)
    return np.concatenate((centre - 0.5 * size, centre + 0.5 * size))


class FirstFrameBox:
    """A box for the first frame only (the user's click): the filter starts from it and then tracks alone; after
    a failure it keeps predicting (there is no box to re-start from).

    Shape: box (4,) ``(x0, y0, x1, y1)``
    """

    def __init__(self, box) -> None:
        self.box, self.used = np.asarray(box, dtype=np.float64).reshape(4), False

    def __call__(self, frame: Frame, annotation: ObjectAnnotation | None) -> np.ndarray | None:
        if self.used:
            return None
        self.used = True
        return self.box


class DetectionBoxes:
    """Boxes of a detector, per image id (e.g. from :mod:`datamodules.detections`); a frame without a detection
    gets None. The tracker decides what a box is for (:meth:`rbpf.filter.PoseRBPF.step`): to start, to re-start
    after a failure (when lost with no detection it keeps predicting and re-starts from the next one), or every
    frame for ``gt_box`` / ``single_frame``.

    Args:
        boxes: ``{im_id: (x0, y0, x1, y1)}``.
    """

    def __init__(self, boxes: dict) -> None:
        self.boxes = {int(k): np.asarray(v, dtype=np.float64).reshape(4) for k, v in boxes.items()}

    def __call__(self, frame: Frame, annotation: ObjectAnnotation | None) -> np.ndarray | None:
        return self.boxes.get(int(frame.im_id))


def associate_boxes(candidates: Mapping[int, Sequence[tuple]], im_ids: Sequence[int], n_targets: int,
                    min_iou: float = 0.3, max_age: int = 10) -> list[dict[int, np.ndarray]]:
    """Split the boxes of several instances of one object into one box track per target (tracking by
    detection), so each instance is tracked as its own target.

    Per image in order, the candidates are matched greedily to the
    targets by the IoU of a candidate with the target's last box (highest first, at least ``min_iou``); a
    candidate left over (best score first) starts a target that has no box yet, or one whose last box is older
    than ``max_age`` images (its instance was lost), the oldest first. Any other left-over candidate is dropped (a false
    positive, or an instance beyond ``n_targets``). With one target and no box yet, the best-scoring candidate
    starts it, as a single-object tracker does.

    Args:
        candidates: ``{im_id: [(box, score), ...]}``; an image without an entry has no detection.
        im_ids: the images in tracking order.
        n_targets: the number of targets (instances of the object in the scene).

    Returns:
        one ``{im_id: box}`` per target, for :class:`DetectionBoxes`.
    """
    if int(n_targets) < 1:
        raise ValueError(f"associate_boxes: n_targets must be >= 1, got {n_targets}")
    tracks: list[dict[int, np.ndarray]] = [{} for _ in range(int(n_targets))]
    last: list[tuple[int, np.ndarray] | None] = [None] * int(n_targets)  # (position of the image, box)
    for pos, im_id in enumerate(im_ids):
        cands = sorted(candidates.get(int(im_id), ()), key=lambda bs: -float(bs[1]))
        boxes = [np.asarray(b, dtype=np.float64).reshape(4) for b, _ in cands]
        pairs = sorted(((box_iou(box, last[k][1]), i, k) for i, box in enumerate(boxes)
                        for k in range(len(tracks)) if last[k] is not None), reverse=True)
        assigned = {}
        for iou, i, k in pairs:
            if iou < min_iou:
                break
            if i not in assigned and k not in assigned.values():
                assigned[i] = k
        free = [k for k in range(len(tracks)) if k not in assigned.values()
                and (last[k] is None or pos - last[k][0] > int(max_age))]
        free.sort(key=lambda k: -1 if last[k] is None else last[k][0])
        for i in range(len(boxes)):
            if i not in assigned and free:
                assigned[i] = free.pop(0)
        for i, k in assigned.items():
            tracks[k][int(im_id)] = boxes[i]
            last[k] = (pos, boxes[i])
    return tracks


@dataclass
class FrameResult:
    """One tracked frame: what went in (frame, the target's annotation if any, the box) and what came out."""

    index: int
    frame: Frame
    annotation: ObjectAnnotation | None
    box: np.ndarray | None
    estimate: Estimate | None
    record: FrameRecord
    step_s: float
    _summary: Callable[[], Tensor | None] = field(default=lambda: None, repr=False)
    _cached: tuple = field(default=(), repr=False)

    @property
    def diagnostics(self) -> dict:
        return {} if self.estimate is None else self.estimate.diagnostics

    def summary(self) -> Tensor | None:
        """The tracker's rotation summary after this frame (computed once, on first use; None without an
        estimate)."""
        if not self._cached:
            self._cached = (self._summary() if self.estimate is not None else None,)
        return self._cached[0]


class Callback:
    """Hooks of :func:`run_sequence`; override what you need."""

    def on_frame(self, tracker: Tracker, result: FrameResult) -> None:
        pass

    def on_end(self, tracker: Tracker, results: list[FrameResult]) -> None:
        pass


def run_sequence(tracker: Tracker, frames: Sequence[Frame] | Iterable[Frame], boxes: BoxSource, obj_id: int,
                 callbacks: Sequence[Callback] = (), max_frames: int | None = None,
                 progress: Callable[[Iterable], Iterable] | None = None) -> list[FrameResult]:
    """Track ``obj_id`` through ``frames``: each frame's box from ``boxes``, one ``tracker.step``, a
    :class:`FrameResult` handed to every callback.

    Args:
        tracker: a :class:`Tracker`.
        frames: indexable sequence (``len`` and ``[i]``) or any iterable of frames.
        boxes: a :data:`BoxSource`.
        obj_id: the target's id (its annotation, when the frame has one, goes to the box source and recorders).
        callbacks: :class:`Callback` s, called in order.
        max_frames: stop after this many frames.
        progress: wraps the frame iterator (e.g. ``tqdm``).

    Returns:
        the :class:`FrameResult` of every frame.
    """
    if hasattr(frames, "__len__") and hasattr(frames, "__getitem__"):
        n = len(frames) if max_frames is None else min(len(frames), int(max_frames))
        source: Iterable[Frame] = (frames[i] for i in range(n))
    else:
        source = frames
    it = enumerate(source)
    if progress is not None:
        it = progress(it)
    results = []
    for i, frame in it:
        if max_frames is not None and i >= max_frames:
            break
        ann = frame.annotation(obj_id)
        box = boxes(frame, ann)
        t0 = time.perf_counter()
        est = tracker.step(frame, box)
        step_s = time.perf_counter() - t0
        d = {} if est is None else est.diagnostics
        rec = FrameRecord(frame.im_id, None, None, time_s=step_s, lost=bool(tracker.lost),
                          reinit=bool(d.get("initialized", False)) and tracker.temporal)
        if est is not None:
            rec.R, rec.t = est.R.double().cpu().numpy(), est.t.double().cpu().numpy()
            rec.score = float(d["max_similarity"])
        result = FrameResult(i, frame, ann, box, est, rec, step_s, tracker.rotation_summary)
        for cb in callbacks:
            cb.on_frame(tracker, result)
        results.append(result)
    for cb in callbacks:
        cb.on_end(tracker, results)
    return results


class DiagnosticsRecorder(Callback):
    """One row per frame, annotated or not (box, the pose as ``tx ty tz`` metres and quaternion ``qw qx qy qz``,
    ESS, max similarity, entropy, distinct distributions, lost, re-initialised, the failure checks' measures
    where they ran (``box_iou``: ``filter.box_check_iou``; ``depth_violation``: ``filter.depth_check``;
    ``redetect_gain``: ``filter.redetect_every``), visible
    fraction, step and per-stage milliseconds) → :meth:`write` as CSV.

    Args:
        origin_offset: ``ObjectModel.origin_offset`` of a re-centred object: the poses are written in the mesh
            file's frame, as ``estimates.csv`` is (None: in the model frame, which is then the same).
    """

    COLUMNS = ("frame", "im_id", "has_box", "has_estimate", "tx", "ty", "tz", "qw", "qx", "qy", "qz", "ess",
               "max_similarity", "entropy", "unique", "lost", "reinit", "box_iou", "depth_violation", "redetect_gain",
               "visib_fract", "step_ms") \
        + tuple(f"{s}_ms" for s in STAGES)

    def __init__(self, origin_offset=None) -> None:
        self.rows: list[dict] = []
        self.origin_offset = None if origin_offset is None or not np.any(origin_offset) \
            else np.asarray(origin_offset, dtype=np.float64)

    def on_frame(self, tracker: Tracker, result: FrameResult) -> None:
        d, ann, rec = result.diagnostics, result.annotation, result.record
        pose = {}
        if rec.R is not None:
            q = matrix_to_quaternion(torch.as_tensor(rec.R, dtype=torch.float64)).tolist()
            t = rec.t
            if self.origin_offset is not None:
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = rec.R, rec.t
                t = pose_to_mesh_frame(T, self.origin_offset)[:3, 3]
            pose = dict(zip(("tx", "ty", "tz"), (round(float(v), 6) for v in t)),
                        **dict(zip(("qw", "qx", "qy", "qz"), (round(v, 8) for v in q))))
        self.rows.append({"frame": result.index, "im_id": result.frame.im_id, "has_box": result.box is not None,
                          "has_estimate": result.estimate is not None, **pose, "ess": d.get("ess", ""),
                          "max_similarity": d.get("max_similarity", ""), "entropy": d.get("entropy", ""),
                          "unique": d.get("unique", ""), "lost": rec.lost, "reinit": rec.reinit,
                          "box_iou": d.get("box_iou", ""), "depth_violation": d.get("depth_violation", ""),
                          "redetect_gain": d.get("redetect_gain", ""),
                          "visib_fract": "" if ann is None or ann.visib_fract is None else ann.visib_fract,
                          "step_ms": round(1e3 * result.step_s, 3),
                          **{f"{k}_ms": round(1e3 * v, 3) for k, v in d.get("timings", {}).items() if k in STAGES}})

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(self.COLUMNS), restval="")
            w.writeheader()
            w.writerows(self.rows)
        return path


class EvaluationRecorder(Callback):
    """The annotated frames for scoring: records (with per-frame rotation coverage when ``coverage``), their
    ground-truth poses, visible fractions and, with ``keep_views``, (depth, intrinsics) for VSD."""

    def __init__(self, grid, spec: CoverageSpec | None = None, coverage: bool = True, keep_views: bool = False) -> None:
        self.grid, self.spec, self.coverage, self.keep_views = grid, spec or CoverageSpec(), bool(coverage), bool(keep_views)
        self.records: list[FrameRecord] = []
        self.gt: list[np.ndarray] = []
        self.visib: list[float] = []
        self.views: list = []

    def on_frame(self, tracker: Tracker, result: FrameResult) -> None:
        ann, rec = result.annotation, result.record
        if ann is None:
            return
        if result.estimate is not None and self.coverage:
            summary = result.summary()
            if summary is not None:
                rec.coverage, rec.baseline_coverage = frame_coverage(summary, self.grid, ann.pose[:3, :3], rec.t,
                                                                     rec.R, self.spec)
        self.records.append(rec)
        self.gt.append(ann.pose)
        self.visib.append(1.0 if ann.visib_fract is None else ann.visib_fract)
        self.views.append((result.frame.depth, result.frame.intrinsics) if self.keep_views else None)


class DistributionSnapshot(Callback):
    """The rotation summary, ground-truth pose and estimated translation of frame ``index`` (for the
    distribution plot); ``snapshot`` stays None when that frame has no summary or annotation."""

    def __init__(self, index: int) -> None:
        self.index, self.snapshot = int(index), None

    def on_frame(self, tracker: Tracker, result: FrameResult) -> None:
        if result.index != self.index or result.annotation is None:
            return
        summary = result.summary()
        if summary is not None:
            self.snapshot = (summary.detach().float().cpu(), result.annotation.pose, result.record.t)


class OverlayRecorder(Callback):
    """Overlay images of every ``every``-th frame: the annotated box, the tracker's RoIs, the model rendered
    at the estimate and a status line (see :func:`rbpf.viz.tracking_overlay`); kept in ``images``, or written
    frame by frame to ``stream`` (e.g. :class:`rbpf.viz.VideoStream`, closed at the end).

    Args:
        obj: the tracked :class:`rbpf.objects.ObjectModel`.
        renderer_fn: returns the shared :class:`rbpf.render.Renderer`.
        every: frame stride.
        stream: anything with ``write(image)`` and ``close()``, or None.
    """

    def __init__(self, obj, renderer_fn: Callable, every: int = 1, stream=None) -> None:
        if int(every) < 1:
            raise ValueError(f"overlay every must be >= 1, got {every}")
        self.obj, self.renderer_fn, self.every, self.stream = obj, renderer_fn, int(every), stream
        self.images: list[np.ndarray] = []
        self.written = 0

    def on_frame(self, tracker: Tracker, result: FrameResult) -> None:
        from rbpf import viz

        if result.index % self.every:
            return
        rec, frame, ann = result.record, result.frame, result.annotation
        render = None
        if rec.R is not None:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = rec.R, rec.t
            out = self.renderer_fn().render([(self.obj, T)], frame.intrinsics)
            render = (out.color, out.depth)
        text = f"#{result.index} sim {rec.score:.2f}" + (" LOST" if rec.lost else "") + (" reinit" if rec.reinit else "")
        image = viz.tracking_overlay(frame.image, gt_box=None if ann is None else ann.box,
                                     particle_boxes=tracker.particle_boxes(frame, result.box), render=render, text=text)
        if self.stream is not None:  # written now, not held (a 2,000-frame video would need gigabytes)
            self.stream.write(image)
        else:
            self.images.append(image)
        self.written += 1

    def on_end(self, tracker: Tracker, results: list[FrameResult]) -> None:
        if self.stream is not None:
            self.stream.close()
