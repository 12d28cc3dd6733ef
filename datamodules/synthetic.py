"""Synthetic tracking sequences written as a real BOP-format folder (read back by :mod:`datamodules.bop`).

Each object follows a smooth random 6-D trajectory in view of the camera (translation: a bounded
sum-of-sinusoids path re-timed to a smooth speed profile; rotation: an integrated smooth angular velocity),
rendered over a real photo (scikit-image's bundled photos via :func:`datamodules.backgrounds.packaged_photos`)
with moving procedural occluders (:func:`rbpf.objects.distractor_objects`), optional spans where a panel
covers the first object completely, a noisy depth image with missing pixels, and optional camera motion.

Output layout (BOP; see :mod:`datamodules.bop`)::

    <out_dir>/models/models_info.json, obj_<id:06d>.ply       (millimetres)
    <out_dir>/<split>/<scene_id:06d>/scene_camera.json, scene_gt.json, scene_gt_info.json,
                                      rgb/, depth/, mask/, mask_visib/

Usage::

    python -m datamodules.synthetic --out outputs/sequences/demo --frames 60 --seed 0 [--difficulty hard]

Convention:
    Metres and radians in code; the files use BOP's millimetres (``cam_t_m2c``, diameters, depth ·
    depth_scale). Object ids are 1-based in the order of ``objects``. Camera frame = OpenCV; with camera
    motion the world frame is the first camera frame and ``scene_camera.json`` also holds ``cam_R_w2c`` /
    ``cam_t_w2c``. ``bbox_obj`` is the box of the projected mesh vertices (not clipped to the image),
    ``bbox_visib`` the box of the visible mask, both in BOP's pixel-index convention.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from datamodules.backgrounds import BackgroundSource, packaged_photos
from datamodules.bop import mask_bop_box
from rbpf.camera import Intrinsics
from rbpf.objects import ObjectModel, default_object, distractor_objects
from rbpf.render import Renderer, random_lights

__all__ = [
    "synthetic_scene",
    "SequenceConfig",
    "PRESETS",
    "smooth_signal",
    "object_trajectory",
    "camera_trajectory",
    "background_image",
    "generate_sequence",
    "main",
]

_VIEW_FILL = 0.8  # the object's bounding sphere stays within this fraction of the half image
_PANEL_DEPTH = 0.6  # a full-occlusion panel sits at this fraction of the target's distance
_PANEL_MARGIN = 1.25  # angular margin by which the panel exceeds the target's bounding sphere


@dataclass(frozen=True)
class SequenceConfig:
    """Everything that defines a synthetic sequence; ``conf/data/synthetic.yaml`` maps onto it 1:1.

    Args:
        n_frames: number of frames.
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point; None → image centre ``((width - 1) / 2, (height - 1) / 2)``.
        fps: frame rate (the speeds below are per second).
        z_min, z_max: range of the object's distance along the optical axis (metres).
        speed_min, speed_max: range of the smooth translation-speed profile (m/s).
        angular_speed_min_deg, angular_speed_max_deg: range of the angular-speed profile (degrees/s).
        n_occluders: moving procedural occluders passing between the camera and the objects.
        full_occlusion: ``(start, length)`` frame spans in which a panel hides the first object entirely.
        occlusion_ramp: frames over which the panel slides in before and out after each span.
        depth_noise_std: std of the additive Gaussian depth noise (metres).
        depth_dropout: fraction of depth pixels set to 0 (missing).
        background_depth: depth of the fronto-parallel wall behind the scene (metres; 0 = empty).
        depth_scale: BOP depth unit in millimetres (uint16 value · depth_scale = mm).
        camera_motion: move the camera smoothly; object poses in the camera frame include that motion.
        camera_translation: bound of the camera's translation per axis from its start (metres).
        camera_rotation_deg: bound of the camera's rotation-vector components from its start (degrees).
        n_lights: number of random lights (fixed for the sequence).
        backgrounds: ``'heldout'`` — only backgrounds auto-encoder training never sees (the held-out photos
            and procedural families of :meth:`datamodules.backgrounds.BackgroundSource.heldout`), so tracking
            scores measure generalisation — or ``'photos'`` (every bundled photo).
        seed: seed of all randomness.
    """

    n_frames: int = 60
    width: int = 640
    height: int = 480
    fx: float = 572.4
    fy: float = 573.6
    cx: float | None = None
    cy: float | None = None
    fps: float = 30.0
    z_min: float = 0.3
    z_max: float = 1.0
    speed_min: float = 0.05
    speed_max: float = 0.2
    angular_speed_min_deg: float = 20.0
    angular_speed_max_deg: float = 60.0
    n_occluders: int = 2
    full_occlusion: tuple[tuple[int, int], ...] = ((40, 8),)
    occlusion_ramp: int = 4
    depth_noise_std: float = 0.002
    depth_dropout: float = 0.03
    background_depth: float = 1.5
    depth_scale: float = 0.1
    camera_motion: bool = False
    camera_translation: float = 0.03
    camera_rotation_deg: float = 3.0
    n_lights: int = 2
    backgrounds: str = "heldout"
    seed: int = 0

    def __post_init__(self) -> None:
        spans = tuple((int(s), int(n)) for s, n in (tuple(p) for p in self.full_occlusion))
        object.__setattr__(self, "full_occlusion", spans)
        checks = [
            (self.n_frames >= 1, "n_frames must be >= 1"),
            (self.width > 0 and self.height > 0, "width and height must be > 0"),
            (self.fps > 0, "fps must be > 0"),
            (0 < self.z_min <= self.z_max, "need 0 < z_min <= z_max"),
            (0 <= self.speed_min <= self.speed_max, "need 0 <= speed_min <= speed_max"),
            (0 <= self.angular_speed_min_deg <= self.angular_speed_max_deg,
             "need 0 <= angular_speed_min_deg <= angular_speed_max_deg"),
            (self.n_occluders >= 0 and self.occlusion_ramp >= 0 and self.n_lights >= 0,
             "n_occluders, occlusion_ramp and n_lights must be >= 0"),
            (all(0 <= s and n >= 1 and s + n <= self.n_frames for s, n in spans),
             f"full_occlusion spans (start, length) must lie inside the {self.n_frames} frames, got {list(spans)}"),
            (self.depth_noise_std >= 0 and 0 <= self.depth_dropout < 1,
             "need depth_noise_std >= 0 and 0 <= depth_dropout < 1"),
            (self.background_depth >= 0 and self.depth_scale > 0, "need background_depth >= 0 and depth_scale > 0"),
            (self.backgrounds in ("heldout", "photos"), "backgrounds must be 'heldout' or 'photos'"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"SequenceConfig: {message}")

    @classmethod
    def from_preset(cls, difficulty: str, **overrides) -> "SequenceConfig":
        """The ``easy`` / ``medium`` / ``hard`` preset (see :data:`PRESETS`) with field overrides."""
        if difficulty not in PRESETS:
            raise ValueError(f"unknown difficulty {difficulty!r}; expected one of {sorted(PRESETS)}")
        return cls(**{**PRESETS[difficulty], **overrides})

    @classmethod
    def from_mapping(cls, mapping: Mapping) -> "SequenceConfig":
        """Build from a config mapping with exactly the dataclass fields (Hydra's ``_target_`` is ignored)."""
        names = {f.name for f in fields(cls) if f.init}
        keys = set(mapping) - {"_target_"}
        if keys - names:
            raise ValueError(f"synthetic sequence config: unknown keys {sorted(keys - names)}")
        return cls(**{k: mapping[k] for k in keys})

    def intrinsics(self) -> Intrinsics:
        """The camera of the sequence."""
        cx = (self.width - 1) / 2 if self.cx is None else self.cx
        cy = (self.height - 1) / 2 if self.cy is None else self.cy
        return Intrinsics(self.fx, self.fy, cx, cy, self.width, self.height)


#: Difficulty presets as overrides of the :class:`SequenceConfig` defaults (``medium``); the same values are
#: in ``conf/data/synthetic_easy.yaml`` / ``synthetic_hard.yaml``.
PRESETS: dict[str, dict] = {
    "easy": dict(speed_min=0.05, speed_max=0.1, angular_speed_min_deg=20.0, angular_speed_max_deg=40.0,
                 n_occluders=0, full_occlusion=(), depth_noise_std=0.001, depth_dropout=0.01),
    "medium": {},
    "hard": dict(speed_min=0.1, speed_max=0.3, angular_speed_min_deg=45.0, angular_speed_max_deg=90.0,
                 n_occluders=4, full_occlusion=((30, 15),), depth_noise_std=0.004, depth_dropout=0.08,
                 camera_motion=True),
}


def _draw_sinusoids(rng: np.random.Generator, n_components: int = 3,
                    freq_range: tuple[float, float] = (0.05, 0.4)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    freqs = rng.uniform(*freq_range, n_components)
    phases = rng.uniform(0, 2 * np.pi, n_components)
    weights = rng.uniform(0.3, 1.0, n_components)
    return freqs, phases, weights / weights.sum()


def _sinusoids(params: tuple[np.ndarray, np.ndarray, np.ndarray], t: np.ndarray) -> np.ndarray:
    freqs, phases, weights = params
    return (weights[:, None] * np.sin(2 * np.pi * freqs[:, None] * t[None] + phases[:, None])).sum(0)


def smooth_signal(rng: np.random.Generator, t: np.ndarray, n_components: int = 3,
                  freq_range: tuple[float, float] = (0.05, 0.4)) -> np.ndarray:
    """A random sum of ``n_components`` sinusoids of ``t`` (seconds) with values in [-1, 1].

    Shape: t (T,) → (T,)
    """
    return _sinusoids(_draw_sinusoids(rng, n_components, freq_range), t)


def _view_path(shape, tau: np.ndarray, config: SequenceConfig, radius: float) -> np.ndarray:
    """Bounded path: sinusoid sums (a, b, c) ∈ [-1, 1] mapped to image x, image y and depth, so that the
    bounding sphere of ``radius`` stays within ``_VIEW_FILL`` of the half image. Shape: tau (T,) → (T, 3)"""
    K = config.intrinsics()
    half_w = min(K.cx + 0.5, K.width - 0.5 - K.cx) * _VIEW_FILL
    half_h = min(K.cy + 0.5, K.height - 0.5 - K.cy) * _VIEW_FILL
    a, b, c = (_sinusoids(params, tau) for params in shape)
    z = 0.5 * (config.z_min + config.z_max) + 0.5 * (config.z_max - config.z_min) * c
    x = a * np.maximum(half_w * z / K.fx - radius, 0.0)
    y = b * np.maximum(half_h * z / K.fy - radius, 0.0)
    return np.stack((x, y, z), axis=1)


def object_trajectory(rng: np.random.Generator, config: SequenceConfig, radius: float) -> np.ndarray:
    """A smooth random object-to-camera trajectory that keeps the object's bounding sphere in view.

    Translation: a bounded sum-of-sinusoids path in (image x, image y, depth), played at a constant time rate
    chosen so that the mean speed is a random value in ``[speed_min, speed_max]`` and no frame-to-frame step
    exceeds ``speed_max / fps`` (when both cannot hold, the peak bound wins and the mean is lower); the object
    slows down smoothly where the path turns. Rotation: integrated smooth angular velocity whose magnitude
    stays in ``[angular_speed_min_deg, angular_speed_max_deg]``, so every per-frame rotation step lies in that
    range divided by ``fps``.

    Args:
        rng: randomness.
        config: sequence settings (camera, depth range, speeds, ``n_frames``, ``fps``).
        radius: bounding-sphere radius of the object about its origin (metres).

    Returns:
        object-to-camera poses (of the object origin).

    Shape: → (n_frames, 4, 4)
    """
    n, fps = config.n_frames, config.fps
    t = np.arange(n) / fps
    fine = np.arange(10 * (n - 1) + 1) / (10 * fps)  # 10 samples per frame to measure the peak speed
    shape = [_draw_sinusoids(rng) for _ in range(3)]
    mean_speed = rng.uniform(config.speed_min, config.speed_max)

    def speeds(rate: float) -> np.ndarray:
        return np.linalg.norm(np.diff(_view_path(shape, rate * fine, config, radius), axis=0), axis=1) * 10 * fps

    rate = 1.0
    for _ in range(4 if n > 1 else 0):  # time rate giving the drawn mean speed (speed ≈ linear in the rate)
        rate *= mean_speed / max(speeds(rate).mean(), 1e-9)
    for _ in range(20 if n > 1 else 0):  # slow down until no sub-frame speed exceeds speed_max
        peak = speeds(rate).max()
        if peak <= config.speed_max:
            break
        rate *= 0.999 * config.speed_max / peak
    else:
        if n > 1:
            raise ValueError(f"SequenceConfig: cannot keep the speed under speed_max={config.speed_max}")
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = _view_path(shape, rate * t, config, radius)
    w_lo, w_hi = np.deg2rad(config.angular_speed_min_deg), np.deg2rad(config.angular_speed_max_deg)
    w_mag = w_lo + (w_hi - w_lo) * (0.5 + 0.5 * smooth_signal(rng, t))
    d0 = rng.normal(size=3)
    d = d0 / np.linalg.norm(d0) + 0.5 * np.stack([smooth_signal(rng, t) for _ in range(3)], axis=1)
    omega = w_mag[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
    R = Rotation.random(random_state=rng)
    for k in range(n):
        T[k, :3, :3] = R.as_matrix()
        R = Rotation.from_rotvec(omega[k] / fps) * R
    return T


def camera_trajectory(rng: np.random.Generator, config: SequenceConfig) -> np.ndarray:
    """Smooth camera-to-world poses (world = first camera frame when static); identity without camera motion.

    Shape: → (n_frames, 4, 4)
    """
    n = config.n_frames
    T = np.tile(np.eye(4), (n, 1, 1))
    if not config.camera_motion:
        return T
    t = np.arange(n) / config.fps
    sig = np.stack([smooth_signal(rng, t) for _ in range(6)], axis=1)
    sig = 0.5 * (sig - sig[:1])  # start at the identity; |sig| <= 1, so the amplitudes are bounds
    T[:, :3, :3] = Rotation.from_rotvec(np.deg2rad(config.camera_rotation_deg) * sig[:, :3]).as_matrix()
    T[:, :3, 3] = config.camera_translation * sig[:, 3:]
    return T


def background_image(rng: np.random.Generator, width: int, height: int, photos: Sequence[np.ndarray] | None = None,
                     pad: int = 0, kind: str = "photos") -> np.ndarray:
    """The backdrop of a sequence, covering ``(height + 2 pad) × (width + 2 pad)``: with ``kind='heldout'``
    one of :meth:`BackgroundSource.heldout` (a held-out photo or procedural family, half each), else a
    random crop of a real photo.

    Args:
        photos: RGB uint8 photos; default the bundled ones (:func:`datamodules.backgrounds.packaged_photos`).
        pad: extra border on each side (room to shift the view under camera motion).
        kind: ``'photos'`` or ``'heldout'``.

    Shape: → (height + 2 pad, width + 2 pad, 3) uint8
    """
    if kind == "heldout":
        return BackgroundSource.heldout(colour_jitter=0.1).sample(rng, height + 2 * pad, width + 2 * pad)
    photos = packaged_photos() if photos is None else photos
    img = photos[int(rng.integers(len(photos)))]
    W, H = width + 2 * pad, height + 2 * pad
    scale = max(W / img.shape[1], H / img.shape[0]) * rng.uniform(1.0, 1.5)
    size = (max(W, int(np.ceil(img.shape[1] * scale))), max(H, int(np.ceil(img.shape[0] * scale))))
    big = cv2.resize(img, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    y0, x0 = int(rng.integers(0, size[1] - H + 1)), int(rng.integers(0, size[0] - W + 1))
    return np.ascontiguousarray(big[y0 : y0 + H, x0 : x0 + W])


def _ray_basis(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray to ``p`` and two unit vectors perpendicular to it (smooth in ``p`` for points in front)."""
    r = p / np.linalg.norm(p)
    e1 = np.cross([0.0, 1.0, 0.0], r)
    e1 /= np.linalg.norm(e1)
    return r, e1, np.cross(r, e1)


def _panel(rng: np.random.Generator, half_side: float) -> ObjectModel:
    mesh = trimesh.creation.box(extents=(2 * half_side, 2 * half_side, 0.01))
    base = rng.uniform(0.1, 0.9, 3)
    rgb = np.clip(base + rng.uniform(-0.1, 0.1, (len(mesh.vertices), 3)), 0, 1) * 255
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(
        (rgb, np.full((len(rgb), 1), 255)), axis=1).astype(np.uint8))
    return ObjectModel.from_mesh(mesh, "occlusion_panel", n_points=100)


def _occluder_poses(rng: np.random.Generator, config: SequenceConfig, targets: np.ndarray, target_radius: np.ndarray,
                    occluders: list[ObjectModel]) -> list[np.ndarray]:
    """Camera-frame poses of the moving occluders: each sweeps back and forth across the line of sight of
    target ``i % n_objects`` at a fraction of its distance, spinning. Shape: targets (n_obj, n, 4, 4)."""
    n, t = config.n_frames, np.arange(config.n_frames) / config.fps
    poses = []
    for i, occ in enumerate(occluders):
        j = i % len(targets)
        lam = rng.uniform(0.55, 0.8)
        amp = 2.5 * lam * target_radius[j] + 0.5 * occ.diameter
        sweep = np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * t + rng.uniform(0, 2 * np.pi))
        theta = rng.uniform(0, 2 * np.pi)
        spin = rng.normal(size=3)
        spin *= np.deg2rad(rng.uniform(30, 90)) / np.linalg.norm(spin)
        R0 = Rotation.random(random_state=rng)
        T = np.tile(np.eye(4), (n, 1, 1))
        for k in range(n):
            p = targets[j, k, :3, 3]
            _, e1, e2 = _ray_basis(p)
            T[k, :3, 3] = lam * p + amp * sweep[k] * (np.cos(theta) * e1 + np.sin(theta) * e2)
            T[k, :3, :3] = (Rotation.from_rotvec(spin * t[k]) * R0).as_matrix()
        poses.append(T)
    return poses


def _panel_schedule(rng: np.random.Generator, config: SequenceConfig, target: np.ndarray, radius: float):
    """For each full-occlusion span: a panel model and ``{frame: pose}`` covering the target during the span
    and sliding in/out over ``occlusion_ramp`` frames around it."""
    schedule = []
    ramp = config.occlusion_ramp
    for start, length in config.full_occlusion:
        frames = range(max(start - ramp, 0), min(start + length + ramp, config.n_frames))
        need = []
        for k in frames:
            dist = np.linalg.norm(target[k, :3, 3])
            need.append(_PANEL_DEPTH * dist * radius / np.sqrt(max(dist**2 - radius**2, 1e-12)))
        half = _PANEL_MARGIN * max(need)
        panel = _panel(rng, half)
        poses = {}
        for k in frames:
            p = target[k, :3, 3]
            r, e1, e2 = _ray_basis(p)
            alpha = (start - k) if k < start else max(k - (start + length - 1), 0)
            T = np.eye(4)
            T[:3, :3] = np.stack((e1, e2, r), axis=1)
            T[:3, 3] = _PANEL_DEPTH * p + 2.5 * half * alpha / (ramp + 1) * e1
            poses[k] = T
        schedule.append((panel, poses))
    return schedule


def _projected_bop_box(model: ObjectModel, T: np.ndarray, K: Intrinsics) -> list[int]:
    v = model.mesh.vertices @ T[:3, :3].T + T[:3, 3]
    uv = np.round(v[:, :2] / v[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]).astype(int)
    lo, hi = uv.min(0), uv.max(0)
    return [int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1])]


def _write_png(path: Path, image: np.ndarray) -> None:
    """PNG via OpenCV at low compression (several times faster than the default; files stay lossless)."""
    if image.ndim == 3:
        image = image[..., ::-1]  # RGB → OpenCV's BGR
    if not cv2.imwrite(str(path), np.ascontiguousarray(image), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"cannot write {path}")


def _mm(x) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=np.float64).reshape(-1) * 1000.0]


def _write_models(models_dir: Path, objects: Mapping[int, ObjectModel]) -> None:
    """Write ``obj_<id>.ply`` (millimetres) and ``models_info.json`` of ``{obj_id: model}``; the entries of other
    ids already in ``models_info.json`` are kept (a dataset of several scenes shares one models folder)."""
    models_dir.mkdir(parents=True, exist_ok=True)
    info_path = models_dir / "models_info.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    for obj_id, model in objects.items():
        lo, hi = model.bbox
        rec = {"diameter": float(model.diameter * 1000.0),
               "min_x": float(lo[0] * 1000), "min_y": float(lo[1] * 1000), "min_z": float(lo[2] * 1000),
               "size_x": float((hi - lo)[0] * 1000), "size_y": float((hi - lo)[1] * 1000),
               "size_z": float((hi - lo)[2] * 1000)}
        sym = model.symmetry
        if sym.kind in ("discrete", "continuous") and len(sym.transforms) > 1:  # a continuous one may have some too
            rec["symmetries_discrete"] = [
                [float(v) for v in np.concatenate((S[:3, :3], S[:3, 3:] * 1000.0), axis=1).reshape(-1).tolist()
                 + [0.0, 0.0, 0.0, 1.0]] for S in sym.transforms[1:]
            ]
        if sym.kind == "continuous":
            rec["symmetries_continuous"] = [{"axis": [float(a) for a in sym.axis], "offset": _mm(sym.centre)}]
        info[str(obj_id)] = rec
        mesh = model.mesh.copy()
        if isinstance(mesh.visual, trimesh.visual.TextureVisuals):
            mesh.visual = mesh.visual.to_color()
        mesh.apply_scale(1000.0)
        mesh.export(models_dir / f"obj_{obj_id:06d}.ply")
    info_path.write_text(json.dumps(dict(sorted(info.items(), key=lambda kv: int(kv[0]))), indent=2))


def generate_sequence(
    out_dir: str | Path,
    objects: Sequence[ObjectModel] | None = None,
    config: SequenceConfig | None = None,
    renderer: Renderer | None = None,
    split: str = "test",
    scene_id: int = 0,
    obj_ids: Sequence[int] | None = None,
) -> Path:
    """Render a synthetic sequence and write it as BOP scene ``<out_dir>/<split>/<scene_id:06d>``.

    An existing folder of that scene is replaced.

    Args:
        out_dir: BOP dataset root to write (``models/`` and ``<split>/``).
        objects: objects to track (obj_id = position + 1); default :func:`rbpf.objects.default_object`.
        config: sequence settings; default ``SequenceConfig()`` (the ``medium`` preset).
        renderer: a renderer to reuse (one is created and closed otherwise).
        split, scene_id: where the scene goes.
        obj_ids: the dataset id of each object (default 1, 2, …); a repeated id makes several instances of one
            object (they must be the same model), each with its own trajectory.

    Returns:
        the scene folder (open it with :meth:`datamodules.bop.BopSequence.from_scene_dir`).
    """
    objects = [default_object()] if objects is None else list(objects)
    if not objects:
        raise ValueError("generate_sequence needs at least one object")
    config = SequenceConfig() if config is None else config
    ids = list(range(1, len(objects) + 1)) if obj_ids is None else [int(i) for i in obj_ids]
    if len(ids) != len(objects) or min(ids) < 1:
        raise ValueError(f"generate_sequence: obj_ids must give one id >= 1 per object, got {obj_ids}")
    models = {}
    for obj_id, model in zip(ids, objects):
        if models.setdefault(obj_id, model) is not model and models[obj_id].digest != model.digest:
            raise ValueError(f"generate_sequence: obj_id {obj_id} is given to two different models")
    K, n = config.intrinsics(), config.n_frames
    rng = np.random.default_rng(config.seed)
    out_dir = Path(out_dir)
    scene = out_dir / split / f"{int(scene_id):06d}"
    if scene.exists():
        shutil.rmtree(scene)
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene / sub).mkdir(parents=True)
    _write_models(out_dir / "models", models)

    radius = np.array([np.linalg.norm(m.mesh.vertices, axis=1).max() for m in objects])
    cam = camera_trajectory(rng, config)
    world = np.stack([object_trajectory(rng, config, r) for r in radius])  # (n_obj, n, 4, 4) in world frame
    poses = np.linalg.inv(cam)[None] @ world  # object-to-camera
    occluders = distractor_objects(rng, config.n_occluders)
    occ_poses = _occluder_poses(rng, config, poses, radius, occluders)
    panels = _panel_schedule(rng, config, poses[0], radius[0])
    lights = random_lights(rng, config.n_lights)
    pad = 0
    if config.camera_motion:
        shift = np.deg2rad(config.camera_rotation_deg) + config.camera_translation / max(config.background_depth, 1.0)
        pad = int(np.ceil(max(K.fx, K.fy) * shift)) + 2  # bounds the background shift below
    backdrop = background_image(rng, K.width, K.height, pad=pad, kind=config.backgrounds)

    own_renderer = renderer is None
    renderer = Renderer(K.width, K.height) if own_renderer else renderer
    camera_json, gt_json, info_json = {}, {}, {}
    try:
        for k in range(n):
            scene_objects = [(m, poses[i, k]) for i, m in enumerate(objects)]
            scene_objects += [(occ, occ_poses[i][k]) for i, occ in enumerate(occluders)]
            scene_objects += [(panel, sched[k]) for panel, sched in panels if k in sched]
            # Background shift from the camera motion (small-angle, background at background_depth).
            w_cam = Rotation.from_matrix(cam[k, :3, :3]).as_rotvec()
            z_bg = max(config.background_depth, 1.0)
            du = -K.fx * (w_cam[1] + cam[k, 0, 3] / z_bg)
            dv = K.fy * (w_cam[0] - cam[k, 1, 3] / z_bg)
            x0, y0 = int(round(pad - du)), int(round(pad - dv))
            background = np.ascontiguousarray(backdrop[y0 : y0 + K.height, x0 : x0 + K.width])
            full = renderer.render(scene_objects, K, lights=lights, background=background, labels=True)

            depth = np.where(full.depth > 0, full.depth, np.float32(config.background_depth)).astype(np.float64)
            depth += rng.normal(0.0, config.depth_noise_std, depth.shape) * (depth > 0)
            depth[rng.random(depth.shape) < config.depth_dropout] = 0.0
            raw = np.clip(np.round(depth * 1000.0 / config.depth_scale), 0, 65535).astype(np.uint16)
            _write_png(scene / "rgb" / f"{k:06d}.png", full.color)
            _write_png(scene / "depth" / f"{k:06d}.png", raw)

            T_w2c = np.linalg.inv(cam[k])
            camera_json[str(k)] = {"cam_K": [float(v) for v in K.K.reshape(-1)],
                                   "depth_scale": float(config.depth_scale),
                                   "cam_R_w2c": [float(v) for v in T_w2c[:3, :3].reshape(-1)],
                                   "cam_t_w2c": _mm(T_w2c[:3, 3])}
            gt_json[str(k)], info_json[str(k)] = [], []
            for i, model in enumerate(objects):
                T = poses[i, k]
                mask_all = renderer.render([(model, T)], K, depth_only=True).depth > 0
                mask_visib = full.labels == i + 1
                n_all, n_visib = int(mask_all.sum()), int(mask_visib.sum())
                gt_json[str(k)].append({"cam_R_m2c": [float(v) for v in T[:3, :3].reshape(-1)],
                                        "cam_t_m2c": _mm(T[:3, 3]), "obj_id": ids[i]})
                info_json[str(k)].append({
                    "bbox_obj": _projected_bop_box(model, T, K), "bbox_visib": mask_bop_box(mask_visib),
                    "px_count_all": n_all, "px_count_valid": int((mask_all & (raw > 0)).sum()),
                    "px_count_visib": n_visib, "visib_fract": n_visib / n_all if n_all else 0.0,
                })
                _write_png(scene / "mask" / f"{k:06d}_{i:06d}.png", mask_all.astype(np.uint8) * 255)
                _write_png(scene / "mask_visib" / f"{k:06d}_{i:06d}.png", mask_visib.astype(np.uint8) * 255)
    finally:
        if own_renderer:
            renderer.close()
    for name, table in (("scene_camera", camera_json), ("scene_gt", gt_json), ("scene_gt_info", info_json)):
        (scene / f"{name}.json").write_text(json.dumps(table, indent=1))
    (scene / "sequence_config.json").write_text(json.dumps(asdict(config), indent=1))
    return scene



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


def occlusion_spans_for(base: SequenceConfig, n_frames: int) -> tuple[tuple[int, int], ...]:
    """``base``'s full-occlusion spans at the same relative place in a sequence of ``n_frames`` (the medium
    preset's frames 40–47 of 60 become 5 of 8, not all 8 frames), at least one frame long; none below 3 frames.
    """
    if n_frames == base.n_frames:
        return tuple(base.full_occlusion)
    if n_frames < 3:
        return ()
    ratio = n_frames / base.n_frames
    out = []
    for s, n in base.full_occlusion:
        length = min(max(1, round(n * ratio)), n_frames - 2)  # a visible frame before and after it
        start = min(max(round(s * ratio), 1), n_frames - length - 1)
        out.append((start, length))
    return tuple(out)


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: write a synthetic BOP sequence of the default object."""
    parser = argparse.ArgumentParser(description="Write a synthetic BOP-format tracking sequence.")
    parser.add_argument("--out", default="outputs/sequences/demo", help="BOP dataset root to write")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--difficulty", choices=sorted(PRESETS), default="medium")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args(argv)
    try:
        base = SequenceConfig.from_preset(args.difficulty)
        scale = args.width / base.width
        spans = occlusion_spans_for(base, args.frames)
        config = replace(base, n_frames=args.frames, seed=args.seed, width=args.width, height=args.height,
                         fx=base.fx * scale, fy=base.fy * scale, full_occlusion=spans)
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    start = time.perf_counter()
    scene = generate_sequence(args.out, config=config)
    hidden = ", ".join(f"{s}-{s + n - 1}" for s, n in spans)
    print(f"{scene} ({args.frames} frames, {time.perf_counter() - start:.1f} s"
          + (f"; fully occluded in frames {hidden})" if spans else ")"))


if __name__ == "__main__":
    main()
