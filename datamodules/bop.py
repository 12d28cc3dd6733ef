"""Reader for datasets in the BOP format (YCB-V, T-LESS, ... and our synthetic sequences).

Where to get the data:
    The BOP benchmark website, https://bop.felk.cvut.cz/datasets/ — per dataset a ``<name>_base.zip``
    (``models_info.json``, camera files), ``<name>_models.zip`` and the split archives. Tracking needs the
    full video split — ``ycbv_test_all.zip``, ``tless_test_primesense_all.zip`` — not ``<name>_test_bop19.zip``,
    which holds only the scored frames. Unzip them all into one folder per dataset.

Expected layout::

    <root>/models/models_info.json            diameter (mm), symmetries_discrete / _continuous
    <root>/models/obj_000001.ply              meshes, millimetres
    <root>/<split>/<scene_id:06d>/
        scene_camera.json                     {im_id: {cam_K (9 floats, row-major), depth_scale}}
        scene_gt.json                         {im_id: [{obj_id, cam_R_m2c (9), cam_t_m2c (3, mm)}, ...]}
        scene_gt_info.json                    {im_id: [{bbox_obj, bbox_visib (x, y, w, h), visib_fract}, ...]}
        rgb/<im_id:06d>.png | .jpg            (T-LESS Primesense and YCB-V: .png; PBR renders: .jpg)
        depth/<im_id:06d>.png                 uint16; millimetres = value · depth_scale
        mask_visib/<im_id:06d>_<gt_idx:06d>.png

Convention:
    Everything is converted to metres on reading (translations, depth, diameters, symmetry offsets); poses are
    object-to-camera 4×4 matrices, in the frame of the dataset's mesh unless an ``origin_offset`` is given (a
    recentred :class:`~rbpf.objects.ObjectModel`: ground truth in the model's frame, and
    :func:`write_estimates` writes back in the mesh's). Boxes become ``(x0, y0, x1, y1)`` edge to edge in the
    continuous pixel coordinates of :mod:`rbpf.camera` (pixel i spans [i − 0.5, i + 0.5]). The BOP toolkit
    writes a mask box as ``x = min column, w = max column − min column`` (pixel indices, no +1), so the
    edge-to-edge box is ``(x − 0.5, y − 0.5, x + w + 0.5, y + h + 0.5)``; :func:`bop_box_to_xyxy` /
    :func:`mask_bop_box` are exact inverses of each other. A box of ``[-1, -1, -1, -1]`` (object not visible)
    reads as None.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from rbpf.camera import Intrinsics
from rbpf.frame import Frame, ObjectAnnotation
from rbpf.io import atomic_path
from rbpf.objects import pose_to_mesh_frame, pose_to_model_frame

log = logging.getLogger(__name__)

__all__ = [
    "write_estimates",
    "read_estimates",
    "bop_object",
    "model_points",
    "DatasetFormatError",
    "require_file",
    "origin_offset_of",
    "load_json",
    "json_field",
    "scene_table",
    "ModelInfo",
    "read_models_info",
    "bop_box_to_xyxy",
    "mask_bop_box",
    "BopSequence",
    "BopDataset",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")


class DatasetFormatError(ValueError):
    """A dataset file exists but does not contain what the reader expects."""


def require_file(path: Path, what: str) -> Path:
    """Return ``path`` or raise a one-line FileNotFoundError naming it and ``what`` it should hold."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing {path}: expected {what}")
    return path


def read_image(path: Path, what: str, ndim: int | None = None, dtypes=None) -> np.ndarray:
    """An image file as an array, with one-line errors naming ``path`` and ``what`` it should hold: an
    unreadable file (a truncated download), or an image of another number of dimensions or ``dtypes``."""
    require_file(path, what)
    try:
        image = iio.imread(path)
    except Exception as err:  # imageio / PIL raise many kinds (a truncated PNG: OSError, SyntaxError, ...)
        raise DatasetFormatError(f"{path}: cannot read this image ({type(err).__name__}: {err}); expected {what}") from None
    if (ndim is not None and image.ndim != ndim) or (dtypes is not None and image.dtype not in dtypes):
        raise DatasetFormatError(f"{path}: expected {what}, got {image.dtype} of shape {image.shape}")
    return image


def load_json(path: Path, what: str):
    """Parse a JSON file, with one-line errors for a missing or malformed file."""
    require_file(path, what)
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise DatasetFormatError(f"{path} is not valid JSON ({err}); expected {what}") from None


def origin_offset_of(value, obj_id: int | None, reader: str) -> np.ndarray:
    """A reader's ``origin_offset`` argument as a (3,) float64 array (zeros for None), checked.

    The offset belongs to one object, so a nonzero one needs ``obj_id``.
    """
    offset = np.zeros(3) if value is None else np.asarray(value, dtype=np.float64).reshape(-1)
    if offset.shape != (3,) or not np.isfinite(offset).all():
        raise ValueError(f"{reader} origin_offset must be 3 finite numbers (metres) or null, got {value!r}")
    if offset.any() and obj_id is None:
        raise ValueError(f"{reader} origin_offset needs obj_id: the offset belongs to the one tracked object")
    return offset


def json_field(record: dict, key: str, path: Path, where: str, size: int | None = None) -> np.ndarray:
    """A numeric field of a JSON record as float64, checked: the record an object, the field present, numeric,
    finite and of ``size`` numbers; one-line errors naming ``path`` and ``where``."""
    if not isinstance(record, dict):
        raise DatasetFormatError(f"{path}: {where} must be a JSON object with '{key}', got {type(record).__name__}")
    if key not in record:
        raise DatasetFormatError(f"{path}: {where} has no field '{key}'")
    try:
        value = np.asarray(record[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetFormatError(f"{path}: {where} field '{key}' must be numbers, got {record[key]!r:.60}") from None
    if size is not None and value.size != size:
        raise DatasetFormatError(f"{path}: {where} field '{key}' must have {size} numbers, got {value.size}")
    if not np.isfinite(value).all():
        raise DatasetFormatError(f"{path}: {where} field '{key}' must be finite, got {value.tolist()}")
    return value


def scene_table(table, path: Path, entries: type) -> dict:
    """A scene's ``{im_id: entry}`` table (``scene_gt.json`` …) checked: an object keyed by image ids, each
    entry an ``entries`` (``list``: of instances; ``dict``: one record). Returns ``table``."""
    if not isinstance(table, dict):
        raise DatasetFormatError(f"{path}: expected a JSON object keyed by image id, got {type(table).__name__}")
    for key, value in table.items():
        if not str(key).isdigit():
            raise DatasetFormatError(f"{path}: key {key!r} is not an image id (a non-negative integer)")
        if not isinstance(value, entries):
            raise DatasetFormatError(f"{path}: image {key} must hold a JSON {'list' if entries is list else 'object'}, "
                                     f"got {type(value).__name__}")
    return table


def _pose(rec: dict, path: Path, where: str) -> np.ndarray:
    """``cam_R_m2c`` and ``cam_t_m2c`` (millimetres) of a ``scene_gt.json`` record as a 4×4 pose in metres,
    checked: a rotation, and an object at least 1 cm in front of the camera (a translation stored in metres
    would put it within a millimetre)."""
    R = json_field(rec, "cam_R_m2c", path, where, 9).reshape(3, 3)
    t = json_field(rec, "cam_t_m2c", path, where, 3)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-2 or np.linalg.det(R) < 0:
        raise DatasetFormatError(f"{path}: {where} cam_R_m2c is not a rotation matrix (row-major 3×3): "
                                 f"{R.round(4).tolist()}")
    if t[2] < 10.0:
        raise DatasetFormatError(f"{path}: {where} cam_t_m2c {t.tolist()} puts the object {t[2]:g} mm in front of "
                                 "the camera; expected millimetres (BOP), z ≥ 10")
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, t / 1000.0
    return pose


@dataclass(frozen=True)
class ModelInfo:
    """Metadata of one BOP object model, in metres.

    Args:
        obj_id: BOP object id.
        diameter: largest distance between two model vertices (metres).
        extents: model bounding-box size (size_x, size_y, size_z) in metres, or None when not given.
        symmetries_discrete: object-frame transforms mapping the model onto itself (translation in metres).
        symmetries_continuous: ``(axis, offset)`` pairs: rotation about ``axis`` through ``offset`` (metres).

    Shape: extents (3,); symmetries_discrete (K, 4, 4); axis, offset (3,)
    """

    obj_id: int
    diameter: float
    extents: np.ndarray | None
    symmetries_discrete: np.ndarray
    symmetries_continuous: tuple[tuple[np.ndarray, np.ndarray], ...]


def read_models_info(path: str | Path) -> dict[int, ModelInfo]:
    """Read ``models_info.json`` (BOP, millimetres) into :class:`ModelInfo` records in metres.

    Args:
        path: the JSON file, or a ``models`` folder containing it.

    Returns:
        ``{obj_id: ModelInfo}``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "models_info.json"
    raw = load_json(path, "BOP models_info.json: {obj_id: {diameter (mm), ...}}")
    infos = {}
    for key, rec in raw.items():
        where = f"object {key}"
        diameter = json_field(rec, "diameter", path, where, 1)[0] / 1000.0
        sizes = ("size_x", "size_y", "size_z")
        extents = np.array([rec[s] for s in sizes], dtype=np.float64) / 1000.0 if all(s in rec for s in sizes) else None
        discrete = []
        for sym in rec.get("symmetries_discrete", []):
            T = np.asarray(sym, dtype=np.float64).reshape(-1)
            if T.size != 16:
                raise DatasetFormatError(f"{path}: {where} symmetries_discrete entries must have 16 numbers")
            T = T.reshape(4, 4)
            T[:3, 3] /= 1000.0
            discrete.append(T)
        continuous = tuple(
            (json_field(sym, "axis", path, where, 3), json_field(sym, "offset", path, where, 3) / 1000.0)
            for sym in rec.get("symmetries_continuous", [])
        )
        infos[int(key)] = ModelInfo(
            int(key), float(diameter), extents, np.asarray(discrete, dtype=np.float64).reshape(-1, 4, 4), continuous
        )
    return infos


def bop_box_to_xyxy(box) -> np.ndarray | None:
    """BOP ``(x, y, w, h)`` (pixel indices of the extreme mask pixels) → edge-to-edge ``(x0, y0, x1, y1)``.

    Returns None for BOP's "not visible" box ``[-1, -1, -1, -1]``.

    Shape: (4,) → (4,)
    """
    x, y, w, h = (float(v) for v in box)
    if w < 0 or h < 0:
        return None
    return np.array([x - 0.5, y - 0.5, x + w + 0.5, y + h + 0.5])


def mask_bop_box(mask: np.ndarray) -> list[int]:
    """BOP box ``[x, y, w, h]`` of a boolean mask as the BOP toolkit computes it; ``[-1] * 4`` when empty.

    Shape: mask (H, W) → 4 ints
    """
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


class BopSequence:
    """One BOP scene as an indexable, iterable sequence of :class:`~rbpf.frame.Frame` (frames load lazily).

    Args:
        root: dataset folder (holds ``models/`` and ``<split>/``).
        split: split folder name, e.g. ``"test"`` or ``"test_primesense"``.
        scene_id: scene number (folder ``<split>/<scene_id:06d>``).
        obj_id: keep only annotations of this object id (all objects when None).
        load_depth: read ``depth/`` (Frame.depth is None otherwise).
        load_masks: read ``mask_visib/`` into ``ObjectAnnotation.mask``.
        box: which BOP box becomes ``ObjectAnnotation.box``: ``"obj"`` (full silhouette, may leave the image)
            or ``"visib"`` (visible part).
        origin_offset: ``ObjectModel.origin_offset`` of a recentred model of ``obj_id`` (metres, the model
            origin in the dataset mesh's frame): its ground-truth poses are converted to the model frame with
            :func:`rbpf.objects.pose_to_model_frame`. None (or zeros): poses as stored.

    Convention: see the module docstring (metres; edge-to-edge boxes).
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        scene_id: int,
        obj_id: int | None = None,
        load_depth: bool = True,
        load_masks: bool = False,
        box: str = "obj",
        origin_offset=None,
    ) -> None:
        if box not in ("obj", "visib"):
            raise ValueError(f"BopSequence box must be 'obj' or 'visib', got {box!r}")
        self.root, self.split, self.scene_id = Path(root), str(split), int(scene_id)
        self.obj_id = None if obj_id is None else int(obj_id)
        self.origin_offset = origin_offset_of(origin_offset, self.obj_id, "BopSequence")
        self.load_depth, self.load_masks, self.box = bool(load_depth), bool(load_masks), box
        self.scene_dir = self.root / self.split / f"{self.scene_id:06d}"
        self._size: tuple[int, int, Path] | None = None  # (width, height, file) of the scene's first RGB image
        if not self.scene_dir.is_dir():
            raise FileNotFoundError(
                f"missing {self.scene_dir}: expected a BOP scene folder <root>/<split>/<scene_id:06d>"
            )
        read = lambda name, what, entries: scene_table(load_json(self.scene_dir / name, what), self.scene_dir / name,
                                                      entries)
        self._camera = read("scene_camera.json", "{im_id: {cam_K, depth_scale}}", dict)
        self._gt = read("scene_gt.json", "{im_id: [{obj_id, cam_R_m2c, cam_t_m2c}]}", list)
        self._gt_info = read("scene_gt_info.json", "{im_id: [{bbox_obj, bbox_visib, visib_fract}]}", list)
        self.im_ids = sorted(int(k) for k in self._gt)
        for name, table in (("scene_camera.json", self._camera), ("scene_gt_info.json", self._gt_info)):
            missing = [i for i in self.im_ids if str(i) not in table]
            if missing:
                raise DatasetFormatError(
                    f"{self.scene_dir / name} lacks image ids {missing[:5]} listed in scene_gt.json"
                )
        if self.obj_id is not None and not any(
            isinstance(rec, dict) and rec.get("obj_id") == self.obj_id for recs in self._gt.values() for rec in recs
        ):
            raise ValueError(f"object {self.obj_id} is not annotated in {self.scene_dir / 'scene_gt.json'}")

    @property
    def scene_gt(self) -> dict:
        """The scene's ``scene_gt.json`` (``{im_id: [record, ...]}``, checked as a table)."""
        return self._gt

    @property
    def scene_gt_info(self) -> dict:
        """The scene's ``scene_gt_info.json`` (``{im_id: [record, ...]}``, checked as a table)."""
        return self._gt_info

    @classmethod
    def from_scene_dir(cls, scene_dir: str | Path, **kwargs) -> "BopSequence":
        """Open ``<root>/<split>/<scene_id:06d>`` directly (e.g. the path :func:`generate_sequence` returns)."""
        scene_dir = Path(scene_dir)
        if not scene_dir.name.isdigit():
            raise ValueError(f"{scene_dir} is not a BOP scene folder (its name must be the 6-digit scene id)")
        return cls(scene_dir.parent.parent, scene_dir.parent.name, int(scene_dir.name), **kwargs)

    def __len__(self) -> int:
        return len(self.im_ids)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def intrinsics(self, index: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of frame ``index`` (position in the sequence) for an image of the given size."""
        im_id = self.im_ids[index]
        path = self.scene_dir / "scene_camera.json"
        K = json_field(self._camera[str(im_id)], "cam_K", path, f"image {im_id}", 9).reshape(3, 3)
        return Intrinsics.from_matrix(K, width, height)

    def _image_path(self, folder: str, im_id: int, extensions=IMAGE_EXTENSIONS) -> Path:
        for ext in extensions:
            path = self.scene_dir / folder / f"{im_id:06d}{ext}"
            if path.is_file():
                return path
        stem = self.scene_dir / folder / f"{im_id:06d}"
        raise FileNotFoundError(f"missing {stem}{{{','.join(extensions)}}}: expected the {folder} image")

    def _check_size(self, path: Path, width: int, height: int) -> None:
        """Refuse an RGB image of another size than the scene's first (as :class:`~datamodules.video.VideoSequence`
        refuses one in a folder): one camera, one ``cam_K`` resolution per scene — an image of another size would
        otherwise get intrinsics for its own size, a far-off-centre warning and a wrong pose. The first image's
        size is read once, from its header, when needed (no image is read up front)."""
        if self._size is None:
            first = self._image_path("rgb", self.im_ids[0])
            if first == path:
                self._size = (width, height, first)
            else:
                try:
                    h, w = iio.improps(first).shape[:2]
                except Exception:  # unreadable: named when that frame is read
                    return
                self._size = (int(w), int(h), first)
        w, h, first = self._size
        if (width, height) != (w, h):
            raise DatasetFormatError(f"{path} is {width}x{height} but the scene's images are {w}x{h} (as "
                                     f"{first.parent.name}/{first.name}); expected one image size per scene")

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames in {self.scene_dir}")
        index %= len(self)
        im_id = self.im_ids[index]
        key = str(im_id)
        rgb_path = self._image_path("rgb", im_id)
        image = read_image(rgb_path, "an 8-bit RGB or grey image", dtypes=(np.uint8,))
        if image.ndim == 2:  # T-LESS Canon/Primesense grey images → RGB
            image = np.repeat(image[..., None], 3, axis=2)
        image = np.ascontiguousarray(image[..., :3])
        height, width = image.shape[:2]
        self._check_size(rgb_path, width, height)
        depth = None
        if self.load_depth:
            cam_path = self.scene_dir / "scene_camera.json"
            scale = float(json_field(self._camera[key], "depth_scale", cam_path, f"image {im_id}", 1)[0])
            if not 0 < scale < np.inf:  # 0 would make every pixel missing depth, silently
                raise DatasetFormatError(f"{cam_path}: image {im_id} depth_scale must be > 0 (millimetres per depth "
                                         f"unit, 1.0 or 0.1 in BOP), got {scale}")
            raw = read_image(self._image_path("depth", im_id, (".png", ".tif")), "a one-channel depth image", ndim=2)
            depth = (raw.astype(np.float64) * (scale / 1000.0)).astype(np.float32)
        objects = []
        gt_path, info_path = self.scene_dir / "scene_gt.json", self.scene_dir / "scene_gt_info.json"
        infos = self._gt_info[key]
        if len(infos) != len(self._gt[key]):
            raise DatasetFormatError(
                f"{info_path}: image {im_id} has {len(infos)} entries, scene_gt.json has {len(self._gt[key])}"
            )
        for gt_idx, (rec, info) in enumerate(zip(self._gt[key], infos)):
            where = f"image {im_id} instance {gt_idx}"
            obj_id = int(json_field(rec, "obj_id", gt_path, where, 1)[0])
            if self.obj_id is not None and obj_id != self.obj_id:
                continue
            pose = _pose(rec, gt_path, where)
            raw_box = json_field(info, f"bbox_{self.box}", info_path, where, 4)
            box = bop_box_to_xyxy(raw_box)
            visib = float(json_field(info, "visib_fract", info_path, where, 1)[0])
            if not 0.0 <= visib <= 1.0:
                raise DatasetFormatError(f"{info_path}: {where} visib_fract must be in [0, 1], got {visib}")
            if box is None and visib > 0:
                raise DatasetFormatError(f"{info_path}: {where} bbox_{self.box} {raw_box.tolist()} has a negative size "
                                         f"but visib_fract is {visib}; expected [-1, -1, -1, -1] only when not visible")
            mask = None
            if self.load_masks:
                mask_path = require_file(
                    self.scene_dir / "mask_visib" / f"{im_id:06d}_{gt_idx:06d}.png", f"the visible mask of {where}"
                )
                mask = read_image(mask_path, f"the visible mask of {where}", ndim=2) > 0
            objects.append(ObjectAnnotation(obj_id, pose_to_model_frame(pose, self.origin_offset), box, visib, mask))
        intrinsics = self.intrinsics(index, width, height)
        try:
            return Frame(image, intrinsics, depth, objects, scene_id=self.scene_id, im_id=im_id)
        except ValueError as exc:  # e.g. a depth image of another size than the RGB one
            raise DatasetFormatError(f"{self.scene_dir}: image {im_id}: {exc}") from None


class BopDataset:
    """A BOP dataset split: lists its scenes and opens them as :class:`BopSequence`.

    Args:
        root: dataset folder (holds ``models/`` and ``<split>/``).
        split: split folder name.
    """

    def __init__(self, root: str | Path, split: str) -> None:
        self.root, self.split = Path(root), str(split)
        split_dir = self.root / self.split
        if not split_dir.is_dir():
            raise FileNotFoundError(f"missing {split_dir}: expected a BOP split folder of <scene_id:06d> scenes")
        self.scene_ids = sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())
        if not self.scene_ids:
            raise DatasetFormatError(f"{split_dir} holds no <scene_id:06d> scene folders")

    def __len__(self) -> int:
        return len(self.scene_ids)

    def __iter__(self):
        return (self.sequence(s) for s in self.scene_ids)

    def sequence(self, scene_id: int, **kwargs) -> BopSequence:
        """Open one scene; ``kwargs`` go to :class:`BopSequence`."""
        return BopSequence(self.root, self.split, scene_id, **kwargs)

    def models_info(self) -> dict[int, ModelInfo]:
        """``models/models_info.json`` of the dataset, in metres."""
        return read_models_info(self.root / "models" / "models_info.json")

    def model_path(self, obj_id: int) -> Path:
        """Mesh file ``models/obj_<obj_id:06d>.ply`` (BOP meshes are in millimetres)."""
        return require_file(self.root / "models" / f"obj_{int(obj_id):06d}.ply", f"the mesh of object {obj_id}")


# -- objects of a dataset ----------------------------------------------------------------------------
def bop_object(bop_root: str | Path, obj_id: int, name: str | None = None, models: str = "models",
               missing_texture: str = "uniform", uniform_color=(0.7, 0.7, 0.7), recentre: bool = False,
               textured: bool | None = None):
    """The :class:`rbpf.objects.ObjectModel` of object ``obj_id`` of a BOP dataset: mesh
    ``<bop_root>/<models>/obj_<obj_id:06d>.ply`` in millimetres (scaled to metres; its texture from the PLY's
    ``TextureFile`` comment when present, vertex colours otherwise), symmetries from ``models_info.json``
    (discrete transforms and continuous axes, metres). T-LESS trains on ``models_cad`` and evaluates on
    ``models`` (bop_toolkit's ``dataset_params``).

    Raises:
        FileNotFoundError / DatasetFormatError: a missing mesh or models_info.json (one line, naming the file).
    """
    from rbpf.objects import ObjectModel, Symmetry

    folder = Path(bop_root) / models
    mesh = require_file(folder / f"obj_{int(obj_id):06d}.ply", f"the mesh of object {obj_id} (BOP, millimetres)")
    infos = read_models_info(require_file(folder / "models_info.json", "BOP models_info.json"))
    if int(obj_id) not in infos:
        raise DatasetFormatError(f"{folder / 'models_info.json'} has no object {obj_id}")
    info = infos[int(obj_id)]
    symmetry = Symmetry()
    if info.symmetries_continuous:  # with its discrete transforms (e.g. T-LESS's flips across the axis)
        axis, offset = info.symmetries_continuous[0]
        symmetry = Symmetry("continuous", np.concatenate([np.eye(4)[None], info.symmetries_discrete.reshape(-1, 4, 4)]),
                            axis / np.linalg.norm(axis), offset)
    elif len(info.symmetries_discrete):
        symmetry = Symmetry("discrete", np.concatenate([np.eye(4)[None], info.symmetries_discrete]))
    model = ObjectModel.load(mesh, name=name or f"obj_{int(obj_id):06d}", scale=0.001,
                             missing_texture=missing_texture, uniform_color=tuple(uniform_color), symmetry=symmetry,
                             textured=textured, recentre=bool(recentre))
    if abs(model.diameter - info.diameter) > 0.02 * info.diameter:
        log.warning("%s: diameter %.1f mm differs from models_info.json's %.1f mm", mesh, 1000 * model.diameter,
                    1000 * info.diameter)
    return model


def model_points(bop_root: str | Path, obj_id: int, models: str = "models") -> np.ndarray:
    """The points BOP scores ADD / ADD-S with: every vertex of ``<bop_root>/<models>/obj_<obj_id:06d>.ply`` as
    stored (none merged, as bop_toolkit's ``inout.load_ply`` reads them), in metres.

    Raises:
        FileNotFoundError / DatasetFormatError: a missing mesh, or one without vertices (one line, naming the file).

    Shape: → (P, 3) float64, object frame of the file
    """
    import trimesh

    path = require_file(Path(bop_root) / models / f"obj_{int(obj_id):06d}.ply", f"the mesh of object {obj_id} (BOP, millimetres)")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds on a broken file
        raise DatasetFormatError(f"{path}: cannot read the model's vertices ({e})") from None
    points = np.asarray(getattr(mesh, "vertices", ()), dtype=np.float64).reshape(-1, 3)
    if not len(points) or not np.isfinite(points).all():
        raise DatasetFormatError(f"{path}: expected finite vertices (x, y, z in millimetres), got {len(points)} rows")
    return points * 0.001


# -- BOP results files ------------------------------------------------------------------------------
def write_estimates(path: str | Path, records, scene_id: int, obj_id: int, origin_offset=None) -> Path:
    """BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time``, R row-major 9 values and t (mm) 3 values,
    space-separated; frames without an estimate are left out (as BOP expects).

    Args:
        origin_offset: ``ObjectModel.origin_offset`` of a recentred model (metres): the estimates (model
            frame) are written in the mesh file's frame, ``t − R c`` (:func:`rbpf.objects.pose_to_mesh_frame`),
            to compare with the dataset's own ground truth. None: written as given.
    """
    path = Path(path)
    offset = np.zeros(3) if origin_offset is None else np.asarray(origin_offset, dtype=np.float64)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scene_id", "im_id", "obj_id", "score", "R", "t", "time"])
        for r in records:
            if r.R is None:
                continue
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = np.asarray(r.R, dtype=np.float64), np.asarray(r.t, dtype=np.float64).reshape(-1)
            T = pose_to_mesh_frame(T, offset)
            R = " ".join(f"{v:.8f}" for v in T[:3, :3].reshape(-1))
            t = " ".join(f"{v:.4f}" for v in T[:3, 3] * 1000.0)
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
