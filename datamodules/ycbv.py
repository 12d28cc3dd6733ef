"""Reader for YCB-Video in its original (PoseCNN) layout, and for its ``points.xyz`` model points.

Where to get the data:
    The PoseCNN project page, https://rse-lab.cs.washington.edu/projects/posecnn/ — ``YCB_Video_Dataset``
    (data/, models/, image_sets/classes.txt, cameras/). The same dataset in BOP format is read by
    :mod:`datamodules.bop` instead.

Expected layout::

    <root>/classes.txt  (or <root>/image_sets/classes.txt)   class names, one per line, index = line + 1
    <root>/data/<seq>/<NNNNNN>-color.png                     RGB
    <root>/data/<seq>/<NNNNNN>-depth.png                     uint16; metres = value / factor_depth
    <root>/data/<seq>/<NNNNNN>-label.png                     per-pixel class index (0 = background)
    <root>/data/<seq>/<NNNNNN>-box.txt                       "class_name x1 y1 x2 y2" per object
    <root>/data/<seq>/<NNNNNN>-meta.mat                      cls_indexes (k×1, 1-based), poses (3×4×k),
                                                             intrinsic_matrix (3×3), factor_depth, center
    <root>/models/<class_name>/points.xyz                    model points, object frame, metres

Convention:
    Poses are object-to-camera ``[R | t]`` in metres, as stored (or, with ``origin_offset``, converted to the
    frame of a recentred :class:`~rbpf.objects.ObjectModel`). ``ObjectAnnotation.obj_id`` is the 1-based
    class index; its mask is ``label == obj_id``. The -box.txt corners are used as given as edge-to-edge
    ``(x0, y0, x1, y1)`` continuous pixel coordinates. ``visib_fract`` is unknown (None) in this layout.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import scipy.io

from datamodules.bop import DatasetFormatError, mask_bop_box, origin_offset_of, read_image, require_file
from rbpf.camera import Intrinsics
from rbpf.frame import Frame, ObjectAnnotation
from rbpf.objects import pose_to_model_frame

__all__ = ["read_classes", "read_points_xyz", "read_meta", "YcbvSequence", "write_bop_scene"]

META_FIELDS = ("cls_indexes", "poses", "intrinsic_matrix", "factor_depth")


def read_classes(path: str | Path) -> list[str]:
    """Class names of ``classes.txt`` in index order (index = position + 1)."""
    path = require_file(Path(path), "YCB-Video class names, one per line")
    names = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    if not names:
        raise DatasetFormatError(f"{path} lists no class names")
    return names


def read_points_xyz(path: str | Path) -> np.ndarray:
    """Model points of ``models/<class>/points.xyz`` (whitespace-separated x y z per line, metres).

    Shape: → (N, 3) float64
    """
    path = require_file(Path(path), "model points, 'x y z' per line in metres")
    try:
        points = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise DatasetFormatError(f"{path}: cannot parse 'x y z' rows ({err})") from None
    if points.shape[1] != 3 or len(points) == 0:
        raise DatasetFormatError(f"{path}: expected N rows of 3 numbers, got shape {points.shape}")
    return points


def read_meta(path: str | Path) -> dict[str, np.ndarray]:
    """The fields of a ``-meta.mat`` file that the reader uses, shape-checked.

    Returns:
        ``cls_indexes`` (k,) int, ``poses`` (k, 4, 4) float64 object-to-camera, ``intrinsic_matrix`` (3, 3),
        ``factor_depth`` float.
    """
    path = require_file(Path(path), "a YCB-Video -meta.mat (MATLAB) file")
    try:
        mat = scipy.io.loadmat(path)
    except (ValueError, OSError) as err:
        raise DatasetFormatError(f"{path} is not a readable MATLAB file ({err})") from None
    missing = [f for f in META_FIELDS if f not in mat]
    if missing:
        raise DatasetFormatError(f"{path} lacks fields {missing}; expected {list(META_FIELDS)}")
    cls = np.asarray(mat["cls_indexes"]).reshape(-1).astype(np.int64)
    poses = np.asarray(mat["poses"], dtype=np.float64)
    if poses.ndim == 2:  # MATLAB drops the trailing singleton axis of a single-object frame
        poses = poses[:, :, None]
    if poses.shape != (3, 4, len(cls)):
        raise DatasetFormatError(f"{path}: poses must be 3x4x{len(cls)} to match cls_indexes, got {poses.shape}")
    T = np.tile(np.eye(4), (len(cls), 1, 1))
    T[:, :3, :] = poses.transpose(2, 0, 1)
    K = np.asarray(mat["intrinsic_matrix"], dtype=np.float64)
    if K.shape != (3, 3):
        raise DatasetFormatError(f"{path}: intrinsic_matrix must be 3x3, got {K.shape}")
    factor = float(np.asarray(mat["factor_depth"]).reshape(-1)[0])
    if not factor > 0:
        raise DatasetFormatError(f"{path}: factor_depth must be > 0, got {factor}")
    return {"cls_indexes": cls, "poses": T, "intrinsic_matrix": K, "factor_depth": factor}


def _read_boxes(path: Path) -> dict[str, np.ndarray]:
    boxes = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            boxes[parts[0]] = np.array([float(v) for v in parts[1:]], dtype=np.float64)
        except ValueError:
            raise DatasetFormatError(f"{path}:{n}: expected 'class_name x1 y1 x2 y2', got {line!r}") from None
        if boxes[parts[0]].size != 4:
            raise DatasetFormatError(f"{path}:{n}: expected 'class_name x1 y1 x2 y2', got {line!r}")
    return boxes


class YcbvSequence:
    """One YCB-Video sequence (``data/<seq>``) as an indexable, iterable sequence of Frames (lazy).

    Args:
        root: ``YCB_Video_Dataset`` folder.
        seq: sequence folder name under ``data/``, e.g. ``"0048"``.
        classes_file: class-name list; default ``<root>/classes.txt``, else ``<root>/image_sets/classes.txt``.
        obj_id: keep only annotations of this 1-based class index (all when None).
        load_depth: read ``-depth.png``.
        load_masks: read ``-label.png`` into per-object masks.
        origin_offset: ``ObjectModel.origin_offset`` of a recentred model of ``obj_id`` (metres): its poses
            are converted to the model frame (:func:`rbpf.objects.pose_to_model_frame`). None: as stored.

    Convention: see the module docstring.
    """

    def __init__(
        self,
        root: str | Path,
        seq: str = "0000",
        classes_file: str | Path | None = None,
        obj_id: int | None = None,
        load_depth: bool = True,
        load_masks: bool = True,
        origin_offset=None,
    ) -> None:
        self.root = Path(root)
        self.seq_dir = self.root / "data" / str(seq)
        if not self.seq_dir.is_dir():
            raise FileNotFoundError(f"missing {self.seq_dir}: expected a YCB-Video sequence folder <root>/data/<seq>")
        if classes_file is None:
            candidates = [self.root / "classes.txt", self.root / "image_sets" / "classes.txt"]
            classes_file = next((c for c in candidates if c.is_file()), candidates[0])
        self.classes = read_classes(classes_file)
        self.obj_id = None if obj_id is None else int(obj_id)
        if self.obj_id is not None and not 1 <= self.obj_id <= len(self.classes):
            raise ValueError(f"obj_id {self.obj_id} is not a class index 1..{len(self.classes)} of {classes_file}")
        self.origin_offset = origin_offset_of(origin_offset, self.obj_id, "YcbvSequence")
        self.load_depth, self.load_masks = bool(load_depth), bool(load_masks)
        self.frame_ids = sorted(p.name[: -len("-color.png")] for p in self.seq_dir.glob("*-color.png"))
        if not self.frame_ids:
            raise DatasetFormatError(f"{self.seq_dir} holds no NNNNNN-color.png images")
        #: the frames' image ids in order: the file number (their position for another name)
        self.im_ids = [int(f) if f.isdigit() else i for i, f in enumerate(self.frame_ids)]

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def class_name(self, obj_id: int) -> str:
        """Name of the 1-based class index ``obj_id``."""
        return self.classes[int(obj_id) - 1]

    def model_points(self, obj_id: int) -> np.ndarray:
        """``models/<class>/points.xyz`` of class index ``obj_id`` (metres). Shape: → (N, 3)"""
        return read_points_xyz(self.root / "models" / self.class_name(obj_id) / "points.xyz")

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames in {self.seq_dir}")
        stem = self.seq_dir / self.frame_ids[index % len(self)]
        image = read_image(Path(f"{stem}-color.png"), "an 8-bit RGB image", ndim=3, dtypes=(np.uint8,))[..., :3]
        meta = read_meta(Path(f"{stem}-meta.mat"))
        height, width = image.shape[:2]
        depth = None
        if self.load_depth:
            raw = read_image(Path(f"{stem}-depth.png"), "the uint16 depth image", ndim=2)
            depth = (raw.astype(np.float64) / meta["factor_depth"]).astype(np.float32)
        label = read_image(Path(f"{stem}-label.png"), "the label image", ndim=2) if self.load_masks else None
        boxes = _read_boxes(require_file(Path(f"{stem}-box.txt"), "'class_name x1 y1 x2 y2' lines"))
        objects = []
        for cls, pose in zip(meta["cls_indexes"], meta["poses"]):
            if not 1 <= cls <= len(self.classes):
                raise DatasetFormatError(f"{stem}-meta.mat: class index {cls} outside 1..{len(self.classes)}")
            if self.obj_id is not None and cls != self.obj_id:
                continue
            mask = None if label is None else label == cls
            pose = pose_to_model_frame(pose, self.origin_offset)
            objects.append(ObjectAnnotation(int(cls), pose, boxes.get(self.class_name(cls)), None, mask))
        return Frame(
            np.ascontiguousarray(image),
            Intrinsics.from_matrix(meta["intrinsic_matrix"], width, height),
            depth,
            objects,
            scene_id=int(self.seq_dir.name) if self.seq_dir.name.isdigit() else 0,
            im_id=self.im_ids[index % len(self)],
        )


def write_bop_scene(root: str | Path, seq: str, out_root: str | Path, split: str = "test",
                    scene_id: int | None = None) -> Path:
    """Write YCB-Video sequence ``data/<seq>`` as BOP scene ``<out_root>/<split>/<scene_id:06d>`` (default
    scene id: the sequence number, as in BOP's ycbv), so :mod:`datamodules.bop` and the dataset runner read it.

    ``im_id`` is the frame number; ``cam_K`` the meta file's intrinsics; ``cam_R_m2c`` / ``cam_t_m2c`` the meta
    poses as stored (t in millimetres, the YCB-Video object frame: BOP's own ycbv models are re-centred, so
    use this scene with ``points.xyz`` / the YCB-Video models, not BOP's); depth copied as its raw uint16 with
    ``depth_scale = 1000 / factor_depth`` mm; ``bbox_visib`` from the label mask, ``bbox_obj`` from ``-box.txt``
    (rounded to BOP's pixel-index box). ``visib_fract`` is not known in this layout: 1 where the label mask is
    non-empty, else 0.

    Returns: the scene folder.
    """
    ycb = YcbvSequence(root, seq, load_depth=False, load_masks=True)
    scene_id = int(ycb.seq_dir.name) if scene_id is None else int(scene_id)
    scene = Path(out_root) / split / f"{scene_id:06d}"
    for sub in ("rgb", "depth"):
        (scene / sub).mkdir(parents=True, exist_ok=True)
    camera, gt, info = {}, {}, {}
    for index, frame_id in enumerate(ycb.frame_ids):
        frame = ycb[index]
        stem = ycb.seq_dir / frame_id
        meta = read_meta(Path(f"{stem}-meta.mat"))
        key = str(frame.im_id)
        shutil.copyfile(f"{stem}-color.png", scene / "rgb" / f"{frame.im_id:06d}.png")
        shutil.copyfile(f"{stem}-depth.png", scene / "depth" / f"{frame.im_id:06d}.png")
        camera[key] = {"cam_K": [float(v) for v in meta["intrinsic_matrix"].reshape(-1)],
                       "depth_scale": 1000.0 / float(meta["factor_depth"])}
        gt[key], info[key] = [], []
        for ann in frame.objects:
            gt[key].append({"cam_R_m2c": [float(v) for v in ann.pose[:3, :3].reshape(-1)],
                            "cam_t_m2c": [float(v) * 1000.0 for v in ann.pose[:3, 3]], "obj_id": int(ann.obj_id)})
            visib = mask_bop_box(ann.mask)
            box = [-1, -1, -1, -1]
            if ann.box is not None:
                x, y = int(round(ann.box[0] + 0.5)), int(round(ann.box[1] + 0.5))
                box = [x, y, int(round(ann.box[2] - 0.5)) - x, int(round(ann.box[3] - 0.5)) - y]
            info[key].append({"bbox_obj": box, "bbox_visib": visib, "px_count_visib": int(ann.mask.sum()),
                              "visib_fract": 1.0 if ann.mask.any() else 0.0})
    for name, table in (("scene_camera", camera), ("scene_gt", gt), ("scene_gt_info", info)):
        (scene / f"{name}.json").write_text(json.dumps(table, indent=1))
    return scene
