"""A user's own footage: a video file or an image folder (RGB), an optional depth folder, intrinsics from a
small YAML / JSON file — no ground truth. Frames stream one at a time (a video is never held in memory).

Intrinsics file (YAML or JSON), one of::

    fx: 572.4   fy: 573.6   cx: 325.3   cy: 242.0      # [width, height: of the calibrated images; frames
                                                       #  resized from them get the intrinsics scaled]
    K: [[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]]
    cam_K: [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]  # BOP style, row-major

Convention: ``im_id`` is the frame's position in the video / folder (0-based). A folder's images are in
natural order of their names (``2.png`` before ``10.png``, as ffmpeg's ``%d.png`` writes them), and so are the
depth images, paired with the frames by position. Depth images are 16-bit PNGs (or float TIFFs) in sensor
units, metres = raw · ``depth_scale``.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import imageio.v3 as iio
import numpy as np
import yaml

from datamodules.bop import origin_offset_of
from rbpf.camera import Intrinsics
from rbpf.frame import Frame

__all__ = ["VideoSequence", "read_intrinsics", "natural_key", "VIDEO_EXTENSIONS", "IMAGE_EXTENSIONS", "DEPTH_EXTENSIONS"]

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DEPTH_EXTENSIONS = (".png", ".tif", ".tiff")

log = logging.getLogger(__name__)


def natural_key(path: Path) -> tuple:
    """Sort key of a file name with its runs of digits compared as numbers: ``2.png`` < ``10.png``."""
    return tuple((0, int(part), part) if part.isdigit() else (1, 0, part.lower())
                 for part in re.split(r"(\d+)", path.name) if part)


def _listing(folder: Path, extensions: tuple[str, ...]) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in extensions), key=natural_key)


def _rescaled_K(K: np.ndarray, size: dict, width: int, height: int, where: str) -> np.ndarray:
    """``K`` of images of ``size`` (``width``, ``height``) for the same images resized to ``width`` × ``height``.

    Convention: pixel centres at integer coordinates (OpenCV), so a resize by ``s`` maps ``x`` to
    ``(x + 0.5) · s − 0.5``. Only a resize keeps the intrinsics meaningful: both sides must be given and scale
    alike (within a pixel of rounding); a crop or another aspect ratio is refused.
    """
    if len(size) < 2:
        key = next(iter(size))
        raise ValueError(f"{where}: {key} is {size[key]} but the images are {width}x{height}: give both width and "
                         "height of the calibrated images to have the intrinsics scaled, or the intrinsics of these images")
    sx, sy = width / size["width"], height / size["height"]
    if abs(sx - sy) * max(size["width"], size["height"]) > 1.0:
        raise ValueError(f"{where}: the intrinsics are of {size['width']}x{size['height']} images but these are "
                         f"{width}x{height}, another aspect ratio (a crop, not a resize): give the intrinsics of these images")
    K = K.copy()
    K[0, 0], K[0, 2] = K[0, 0] * sx, (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
    log.info("%s: intrinsics of %dx%d images scaled to the %dx%d frames", where, size["width"], size["height"],
             width, height)
    return K


#: Without the calibration's width and height, a principal point farther from the frames' centre than this
#: share of their size is refused (an uncropped camera's lies within a few per cent).
OFF_CENTRE_SHARE = 0.15


def read_intrinsics(source, width: int, height: int) -> Intrinsics:
    """Intrinsics from a YAML / JSON file or a mapping (``fx fy cx cy`` | ``K`` 3×3 | ``cam_K`` 9 numbers).

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file and the expected keys.
    """
    where = "intrinsics"
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"missing {path}: expected camera intrinsics (fx, fy, cx, cy) as YAML or JSON")
        where = str(path)
        try:
            source = json.loads(path.read_text()) if path.suffix == ".json" else yaml.safe_load(path.read_text())
        except (ValueError, yaml.YAMLError) as err:
            raise ValueError(f"{path} is not valid YAML / JSON ({str(err).splitlines()[0]})") from None
    if not isinstance(source, dict):
        raise ValueError(f"{where}: expected a mapping with fx, fy, cx, cy (or K / cam_K), got {type(source).__name__}")
    try:
        if "K" in source or "cam_K" in source:
            K = np.asarray(source.get("K", source.get("cam_K")), dtype=np.float64).reshape(3, 3)
        else:
            K = np.array([[source["fx"], 0, source["cx"]], [0, source["fy"], source["cy"]], [0, 0, 1]], dtype=np.float64)
    except (KeyError, ValueError, TypeError) as err:
        raise ValueError(f"{where}: expected fx, fy, cx, cy (numbers) or K (3×3) or cam_K (9 numbers); "
                         f"{type(err).__name__}: {err}") from None
    size = {}
    for key in ("width", "height"):
        if key in source:
            try:
                size[key] = int(source[key])
            except (TypeError, ValueError):
                raise ValueError(f"{where}: {key} must be an integer (pixels), got {source[key]!r}") from None
            if size[key] <= 0:
                raise ValueError(f"{where}: {key} must be a positive number of pixels, got {source[key]!r}")
    if size and (size.get("width", width), size.get("height", height)) != (width, height):
        K = _rescaled_K(K, size, width, height, where)
    try:
        intrinsics = Intrinsics.from_matrix(K, width, height)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    off = max(abs(intrinsics.cx - (width - 1) / 2) / width, abs(intrinsics.cy - (height - 1) / 2) / height)
    if not size and off > OFF_CENTRE_SHARE:  # a calibration of unknown resolution must look like these frames'
        raise ValueError(f"{where}: the principal point ({intrinsics.cx:g}, {intrinsics.cy:g}) lies {100 * off:.0f} % "
                         f"of the frame from the centre of the {width}x{height} frames: calibrated at another "
                         "resolution? add its width and height (the intrinsics are then scaled), or these frames' "
                         "for a cropped camera")
    return intrinsics


class VideoSequence:
    """Frames of a video file or an image folder with intrinsics and optional depth; no annotations.

    Args:
        path: a video file (``.mp4``, ``.avi``, … read by OpenCV) or a folder of images (natural order).
        intrinsics: YAML / JSON file or mapping (see the module docstring).
        depth: folder of depth images (natural order, one per frame), or None.
        depth_scale: metres per depth unit (0.001 for millimetre PNGs).
        scene_id: the ``scene_id`` written into results.
        origin_offset: ``ObjectModel.origin_offset`` of a re-centred tracked object (metres): the results
            writer converts the estimates back to the mesh file's frame with it (zeros: none).

    A video file's frames are counted by decoding it once (its container's frame count is only an estimate).

    Shape: frames (H, W, 3) uint8 RGB; depth (H, W) float32 metres
    """

    def __init__(self, path: str | Path, intrinsics, depth: str | Path | None = None, depth_scale: float = 0.001,
                 scene_id: int = 0, origin_offset=None) -> None:
        self.path, self.scene_id = Path(path), int(scene_id)
        self.origin_offset = origin_offset_of(origin_offset, 1, "VideoSequence")  # one object per video
        if not self.path.exists():
            raise FileNotFoundError(f"missing {self.path}: expected a video file ({', '.join(VIDEO_EXTENSIONS)}) "
                                    "or a folder of images")
        if not float(depth_scale) > 0:
            raise ValueError(f"depth_scale must be > 0 (metres per depth unit), got {depth_scale}")
        self.depth_scale = float(depth_scale)
        if self.path.is_dir():
            self.images = _listing(self.path, IMAGE_EXTENSIONS)
            if not self.images:
                raise FileNotFoundError(f"{self.path} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
            self._count = len(self.images)
            first = self._read_image(0)
        else:
            if self.path.suffix.lower() not in VIDEO_EXTENSIONS:
                raise ValueError(f"{self.path}: unsupported video type {self.path.suffix!r}; expected one of "
                                 f"{VIDEO_EXTENSIONS} or an image folder")
            self.images = None
            cap = self._open()
            try:
                ok, bgr = cap.read()
                if not ok:
                    raise ValueError(f"{self.path}: OpenCV cannot decode this video")
                self._count = 1
                while cap.grab():  # the container's CAP_PROP_FRAME_COUNT is an estimate: count them
                    self._count += 1
            finally:
                cap.release()
            first = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        self.height, self.width = first.shape[:2]
        self.K = read_intrinsics(intrinsics, self.width, self.height)
        self.depths = None
        if depth is not None:
            folder = Path(depth)
            if not folder.is_dir():
                raise FileNotFoundError(f"missing {folder}: expected a folder of depth images, one per frame")
            self.depths = _listing(folder, DEPTH_EXTENSIONS)
            if len(self.depths) < self._count:
                raise ValueError(f"{folder} has {len(self.depths)} depth images for {self._count} frames")

    def _open(self):
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ValueError(f"{self.path}: OpenCV cannot open this video")
        return cap

    def _read_image(self, index: int) -> np.ndarray:
        path = self.images[index]
        try:
            image = iio.imread(path)
        except Exception as err:  # imageio / PIL raise many types
            raise ValueError(f"{path}: cannot read this image ({type(err).__name__}: {err})") from None
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        if image.ndim != 3 or image.dtype != np.uint8:
            raise ValueError(f"{path}: expected an 8-bit RGB image, got {image.dtype} of shape {image.shape}")
        return np.ascontiguousarray(image[..., :3])

    def _where(self, index: int) -> str:
        return str(self.images[index]) if self.images is not None else f"{self.path} frame {index}"

    def _frame(self, index: int, image: np.ndarray) -> Frame:
        depth = None
        if self.depths is not None:
            path = self.depths[index]
            try:
                raw = iio.imread(path)
            except Exception as err:
                raise ValueError(f"{path}: cannot read this depth image ({type(err).__name__}: {err})") from None
            if raw.ndim != 2:
                raise ValueError(f"{path}: expected a one-channel depth image, got shape {raw.shape}")
            if raw.dtype == np.uint8:  # 0–255 units: a visualisation, not a measurement (0.255 m at most)
                raise ValueError(f"{path}: an 8-bit depth image holds no metric depth; expected a 16-bit PNG in "
                                 "sensor units (data.depth_scale metres each) or a float TIFF")
            if raw.dtype.kind == "f" and self.depth_scale == 0.001 and index == 0:
                log.warning("%s: a float depth image read with depth_scale 0.001 (millimetres); if it holds metres, "
                            "set data.depth_scale=1", path)
            depth = (raw.astype(np.float64) * self.depth_scale).astype(np.float32)
        try:
            return Frame(image, self.K, depth, [], scene_id=self.scene_id, im_id=index)
        except ValueError as err:
            where = self._where(index) + ("" if depth is None else f" (depth {self.depths[index].name})")
            raise ValueError(f"{where}: {err}") from None

    @property
    def im_ids(self) -> range:
        """The frames' image ids: their positions (a detections file's ``im_id``)."""
        return range(len(self))

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[Frame]:
        if self.images is not None:
            for i in range(self._count):
                yield self._frame(i, self._read_image(i))
            return
        cap = self._open()
        try:
            index = 0
            while index < self._count:
                ok, bgr = cap.read()
                if not ok:  # counted (grabbed) but not decodable: a corrupt frame, or a truncated file
                    log.warning("%s: decoding stopped at frame %d of %d; the frames after it are not tracked",
                                self.path, index, self._count)
                    break
                yield self._frame(index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                index += 1
        finally:
            cap.release()
