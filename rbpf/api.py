"""The streaming Python API: load a trained object once, then feed it camera frames one by one.

    from rbpf import Tracker

    tracker = Tracker.load("outputs/models/default/cpu", variant="rgbd")
    result = tracker.step(image, K, depth=depth, box=(x0, y0, x1, y1))   # the first frame needs a box
    while ...:
        result = tracker.step(image, K, depth=depth)                     # box only to (re-)start
        if result.ok: use(result.R, result.t)

No Hydra, no files written. Poses are object-to-camera in the OpenCV camera frame, metres, in the mesh file's
own frame (a re-centred object's poses are converted back, see :func:`rbpf.objects.pose_to_mesh_frame`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rbpf.autoencoder import AutoEncoder, load_autoencoder
from rbpf.camera import Intrinsics
from rbpf.codebook import Codebook, CodebookMismatchError, codebook_key, codebook_spread, collapse_warning
from rbpf.filter import FilterConfig, MeshDepthRenderer, PoseRBPF
from rbpf.filter.single_frame import SingleFrameEstimator
from rbpf.filter.sources import resolve_box_fill
from rbpf.precision import usable_device
from rbpf.frame import Frame
from rbpf.objects import (OBJECT_CONFIG_SUFFIXES, ObjectModel, default_object, load_object, pose_to_mesh_frame,
                          read_object_config)
from rbpf.render import LazyRenderer

__all__ = ["Tracker", "TrackResult", "load_models", "build_tracker", "check_filter_settings", "SINGLE_FRAME_KEYS"]

#: The :class:`rbpf.filter.FilterConfig` fields the single-frame baseline reads.
SINGLE_FRAME_KEYS = ("similarity_sigma", "lost_threshold", "box_fill", "bf16_encoder")


def check_filter_settings(settings: dict) -> dict:
    """``settings`` (a ``filter`` config: :class:`~rbpf.filter.FilterConfig` fields and ``variant``) checked as
    the tracker they build will check them, before any model loads: a filter's all, the single-frame baseline's
    :data:`SINGLE_FRAME_KEYS` (its other fields unused). Returns the settings the tracker reads.

    Raises:
        ValueError: in one line, naming the field (``filter config: alpha must be in [0, 1] …``).
    """
    if settings.get("variant") == "single_frame":
        defaults = FilterConfig()
        s = {k: settings.get(k, getattr(defaults, k)) for k in SINGLE_FRAME_KEYS}
        FilterConfig(**s)  # the same checks as the filter's (similarity_sigma=inf, …)
        return s
    FilterConfig.from_dict(settings)
    return dict(settings)

log = logging.getLogger(__name__)


def load_models(models_dir: str | Path, obj: ObjectModel, device="cpu") -> tuple[AutoEncoder, Codebook]:
    """The encoder and codebook of ``models_dir`` (``encoder.pt``, ``codebook.pt``), checked against each other
    and ``obj``: the codebook must have been built with this encoder for this mesh (its provenance key). Warns
    when the codebook is collapsed. A codebook built before it kept the object's diameter (its views' fill,
    :attr:`rbpf.codebook.Codebook.view_fill`) gets ``obj``'s.

    Raises:
        FileNotFoundError: a file is missing. CodebookMismatchError / ValueError: they do not belong together.
    """
    models = Path(models_dir)
    enc_path, book_path = models / "encoder.pt", models / "codebook.pt"
    for path in (enc_path, book_path):
        if not path.is_file():
            raise FileNotFoundError(f"missing {path}: train the encoder and its codebook first "
                                    "(python -m trainers.train object=<name> preset=<preset>)")
    encoder = load_autoencoder(enc_path, device)
    book = Codebook.load(book_path)
    if book.view.size != encoder.hparams()["input_size"]:
        raise ValueError(f"{book_path}: codebook view is {book.view.size}² but the encoder takes "
                         f"{encoder.hparams()['input_size']}²")
    if book.key != codebook_key(obj, book.view, book.grid, encoder):
        built_for = book.meta.get("object")
        differ = "its mesh file, scale or recentre, or the encoder, differ from the ones it was built with"
        which = (f"it was built for object {built_for!r} and this is {obj.name!r}: the name does not count, but "
                 f"{differ}" if built_for not in (None, obj.name) else f"for {obj.name!r}, {differ}")
        raise CodebookMismatchError(f"{book_path} does not belong to {enc_path} and this object ({which}): pass "
                                    "the object settings the models were trained with, or rebuild the codebook "
                                    "with python -m trainers.codebook object=<its object> preset=<its preset> "
                                    "rebuild=true")
    book.meta.setdefault("diameter", float(obj.diameter))  # a codebook built before it kept it (the key: this mesh)
    warning = collapse_warning(book.meta.get("spread") or codebook_spread(book.codes), f"{obj.name} ({book_path})")
    if warning:
        log.warning(warning)
    return encoder, book


def build_tracker(settings, encoder, codebook, obj: ObjectModel, renderer_fn=None, pose_source=None):
    """The tracker of ``settings["variant"]`` (the one builder of the API, ``trainers.track`` and
    ``trainers.evaluate``): :class:`rbpf.filter.PoseRBPF` from the :class:`rbpf.filter.FilterConfig` fields in
    ``settings``, or for ``single_frame`` the :class:`rbpf.filter.single_frame.SingleFrameEstimator` from
    :data:`SINGLE_FRAME_KEYS` (the dataclass defaults where absent).

    Args:
        settings: FilterConfig fields (a mapping); ``box_fill`` unset or None → the codebook views' fill of
            ``obj`` (:func:`rbpf.filter.sources.resolve_box_fill` with its diameter, so codebooks built before
            they stored it work too; another value is refused in one line).
        obj: the tracked object (``rgbd`` renders its depth; its diameter and the codebook's view give
            ``box_fill``).
        renderer_fn: returns the shared renderer (:class:`rbpf.render.LazyRenderer`); needed by ``rgbd``.
        pose_source: the external pose source of ``plusplus`` (:mod:`rbpf.filter.sources`).

    Raises:
        ValueError: a bad setting, ``rgbd`` without a renderer or ``plusplus`` without a pose source.
    """
    settings = dict(settings)
    usable_device(settings.get("device", "cpu"), "filter.device")
    settings["box_fill"] = resolve_box_fill(settings.get("box_fill"), codebook, obj.diameter, obj.name)
    if settings.get("variant") == "single_frame":
        s = check_filter_settings(settings)
        return SingleFrameEstimator(encoder, codebook, s["similarity_sigma"], s["lost_threshold"], s["box_fill"],
                                    s["bf16_encoder"], settings.get("device", "cpu"))
    config = FilterConfig.from_dict(settings)
    if config.variant == "rgbd" and renderer_fn is None:
        raise ValueError("variant rgbd renders depth: give renderer_fn (e.g. rbpf.render.LazyRenderer())")
    if config.variant == "plusplus" and pose_source is None:
        raise ValueError("variant plusplus needs a pose_source (rbpf.filter.sources)")
    depth_renderer = MeshDepthRenderer(renderer_fn(), obj) if config.variant == "rgbd" else None
    return PoseRBPF(config, encoder, codebook, depth_renderer=depth_renderer, pose_source=pose_source)


def _box(box):
    """``box`` unchanged when it is None or numbers (their count and values are checked by the tracker:
    :func:`rbpf.camera.check_box`); a string, a mapping or other objects are refused in one line naming ``box``."""
    if box is None or isinstance(box, torch.Tensor):
        return box
    try:
        if isinstance(box, (str, bytes, dict)):
            raise TypeError
        np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError):
        shown = " ".join(repr(box).split())
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise ValueError(f"box must be 4 numbers x0, y0, x1, y1 (pixels), e.g. box=(38, 35, 78, 64), got "
                         f"{type(box).__name__} {shown}") from None
    return box


@dataclass
class TrackResult:
    """One frame's output of :meth:`Tracker.step`.

    Args:
        R, t: object-to-camera rotation and translation (metres), in the mesh file's frame; None when there is
            nothing to report (no box yet, or the ``single_frame`` / ``gt_box`` variant without a box).
        lost: the tracker flags a failure (it re-starts from the next box it is given).
        score: best cosine similarity of the frame's RoIs to the codebook (None without an estimate).
        diagnostics: ``ess``, ``entropy``, ``unique``, ``initialized``, per-stage ``timings`` (seconds).

    Shape: R (3, 3) float64, t (3,) float64
    """

    R: np.ndarray | None
    t: np.ndarray | None
    lost: bool
    score: float | None
    diagnostics: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """A pose is reported and the tracker does not flag it as lost."""
        return self.R is not None and not self.lost

    @property
    def pose(self) -> np.ndarray | None:
        """The 4×4 object-to-camera transform, or None."""
        if self.R is None:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T


class Tracker:
    """A PoseRBPF variant (or the single-frame baseline) with its encoder and codebook, fed frame by frame.

    Args:
        tracker: a :class:`rbpf.filter.PoseRBPF` or :class:`rbpf.filter.single_frame.SingleFrameEstimator`.
        obj: the tracked object (its ``origin_offset`` converts poses back to the mesh's frame).
    """

    def __init__(self, tracker, obj: ObjectModel, renderer=None) -> None:
        self.tracker, self.object, self._renderer = tracker, obj, renderer

    @classmethod
    def load(cls, models_dir: str | Path, variant: str = "rgb", obj: ObjectModel | dict | str | None = None,
             device: str = "cpu", **settings) -> "Tracker":
        """Build a tracker from a trained models folder.

        Args:
            models_dir: folder with ``encoder.pt`` and ``codebook.pt`` (``paths.models`` of ``trainers.train``).
            variant: ``rgb``, ``rgbd``, ``gt_box`` (a box every frame) or ``single_frame``. (``plusplus`` needs
                an external pose source: build :class:`rbpf.filter.PoseRBPF` directly.)
            obj: the object: an :class:`ObjectModel`, an object config (``conf/object/*.yaml``: the file or its
                mapping), a mesh path, or None for the built-in default object.
            device: ``cpu`` or ``cuda``.
            settings: :class:`rbpf.filter.FilterConfig` fields (e.g. ``num_particles=100``); the defaults are
                the dataclass's.

        Raises:
            ValueError: an unknown setting, a bad value, or models of another object.
        """
        if variant == "plusplus":
            raise ValueError("variant 'plusplus' needs a pose source: build rbpf.filter.PoseRBPF(config, encoder, "
                             "codebook, pose_source=...) directly")
        if variant == "single_frame":
            unknown = sorted(set(settings) - set(SINGLE_FRAME_KEYS))
            if unknown:
                raise ValueError(f"single_frame settings: unknown keys {unknown}; expected a subset of "
                                 f"{sorted(SINGLE_FRAME_KEYS)}")
        check_filter_settings({**settings, "variant": variant, "device": device})  # bad settings fail first
        usable_device(device, "device")  # before the models are moved to it: one line, not torch's
        model = cls._object(obj)
        encoder, book = load_models(models_dir, model, device)
        renderer = LazyRenderer()
        tracker = build_tracker({**settings, "variant": variant, "device": device}, encoder, book, model, renderer)
        return cls(tracker, model, renderer)

    @staticmethod
    def _object(obj) -> ObjectModel:
        if obj is None:
            return default_object()
        if isinstance(obj, ObjectModel):
            return obj
        if isinstance(obj, (str, Path)) and Path(obj).suffix.lower() in OBJECT_CONFIG_SUFFIXES:
            return load_object(read_object_config(obj))
        if isinstance(obj, (str, Path)):
            return load_object({"name": Path(obj).stem, "path": str(obj)})
        return load_object(dict(obj))

    def step(self, image: np.ndarray, K, depth: np.ndarray | None = None, box=None) -> TrackResult:
        """Track one frame.

        Args:
            image: ``(H, W, 3)`` uint8 RGB.
            K: 3×3 intrinsic matrix (array-like) or :class:`rbpf.camera.Intrinsics`.
            depth: ``(H, W)`` float metres (0 / NaN = missing), for ``rgbd``.
            box: ``(x0, y0, x1, y1)`` pixels of the object: needed on the first frame and to re-start after a
                failure; ``gt_box`` and ``single_frame`` need it every frame.

        Raises:
            ValueError: in one line, a ``box`` that is not 4 numbers (a string such as ``"38,35,78,64"``, a
                mapping), or a bad image, ``K``, depth or box (:func:`rbpf.camera.check_box`).
        """
        image = np.asarray(image)
        if not isinstance(K, Intrinsics):
            K = Intrinsics.from_matrix(K, image.shape[1], image.shape[0])
        est = self.tracker.step(Frame(image, K, depth), _box(box))
        if est is None:
            return TrackResult(None, None, bool(self.tracker.lost), None)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = est.R.double().cpu().numpy(), est.t.double().cpu().numpy()
        if np.any(self.object.origin_offset):
            T = pose_to_mesh_frame(T, self.object.origin_offset)
        d = dict(est.diagnostics)
        return TrackResult(T[:3, :3], T[:3, 3], bool(est.lost), float(d.pop("max_similarity")), d)

    def reset(self) -> None:
        """Forget the state: the next frame needs a box again."""
        if isinstance(self.tracker, PoseRBPF):
            self.tracker._drop_state()
        self.tracker.lost = False

    def close(self) -> None:
        """Release the depth renderer (rgbd)."""
        if self._renderer is not None:
            self._renderer.close()

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
