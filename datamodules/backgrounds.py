"""Backgrounds for domain-randomised auto-encoder training and for synthetic sequences: real photos (a
folder such as PASCAL VOC / COCO, or the photos bundled with installed packages) mixed with procedural
families, with a fixed split into the backgrounds training may use and those held out for evaluation.

Procedural families (:data:`FAMILIES`), each a pure function ``(rng, height, width) → uint8 RGB``:
    ``noise``     multi-octave value noise in random colours (cloudy, blotchy, fine grain)
    ``shapes``    random filled rectangles, ellipses and polygons over a random base colour
    ``lines``     random straight lines and polylines of varied width
    ``gradient``  linear or radial gradient between random colours, with faint noise
    ``stripes``   square or sinusoidal stripes at a random angle and period
    ``grain``     anisotropic filtered noise with a dominant orientation (wood, fabric, brushed metal)
    ``cells``     a Voronoi mosaic of flat random colours (tiles, pebbles, mosaics)
    ``checker``   rotated, scaled checkerboards (floors, boards)

Split (:data:`TRAIN_FAMILIES`, :data:`HELDOUT_FAMILIES`, :data:`HELDOUT_PHOTOS`): training never sees the
``grain`` and ``cells`` families nor the held-out photos; the held-out evaluation and the synthetic test
sequences draw only from them, so a lookup score over them is a score on backgrounds training never saw.

Convention:
    Images are uint8 RGB numpy arrays ``(H, W, 3)``. Randomness only through the ``numpy.random.Generator``
    passed in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

__all__ = ["BackgroundSource", "PhotoArchive", "packaged_photos", "folder_photos", "read_photo", "FAMILIES", "TRAIN_FAMILIES",
           "HELDOUT_FAMILIES", "HELDOUT_PHOTOS", "procedural_background"]

# Files shipped inside the scikit-image wheel (skimage/data/); those needing a pooch download are left out.
_COLOUR = ["astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg", "hubble_deep_field.jpg", "retina.jpg",
           "motorcycle_left.png", "motorcycle_right.png", "ihc.png", "color.png"]
_GREY = ["brick.png", "grass.png", "gravel.png", "camera.png", "moon.png", "coins.png", "page.png", "text.png",
         "cell.png", "clock_motion.png"]
#: Photos of other installed packages (path relative to the package folder).
_OTHER = [("matplotlib", "mpl-data/sample_data/grace_hopper.jpg")]
#: Photos that training never uses (evaluation and synthetic test sequences only).
HELDOUT_PHOTOS = ("coffee.png", "motorcycle_right.png", "gravel.png", "page.png", "grace_hopper.jpg")
_EXTENSIONS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def _packaged_files() -> list[Path]:
    import importlib.util

    import skimage

    root = Path(skimage.__file__).parent / "data"
    files = [root / n for n in _COLOUR + _GREY]
    for package, rel in _OTHER:
        spec = importlib.util.find_spec(package)
        if spec is not None and spec.origin is not None:
            files.append(Path(spec.origin).parent / rel)
    return [f for f in files if f.is_file()]


def packaged_photos(split: str = "all") -> list[np.ndarray]:
    """The real photos bundled with installed packages (scikit-image, matplotlib), as RGB uint8.

    Args:
        split: ``'train'`` (all but :data:`HELDOUT_PHOTOS`), ``'heldout'`` (only those) or ``'all'``.
    """
    if split not in ("train", "heldout", "all"):
        raise ValueError(f"photo split must be 'train', 'heldout' or 'all', got {split!r}")
    files = [f for f in _packaged_files()
             if split == "all" or (f.name in HELDOUT_PHOTOS) == (split == "heldout")]
    if not files:
        raise FileNotFoundError(f"no bundled photos of split {split!r} found (scikit-image, matplotlib)")
    return [read_photo(f) for f in files]


def read_photo(path: str | Path) -> np.ndarray:
    """One photo of a user's folder as RGB uint8: its EXIF orientation applied; grey, grey + alpha, palette,
    RGBA (alpha dropped) and CMYK converted to RGB; 16-bit grey scaled by 1 / 257 (not stretched to its maximum).

    Raises:
        ValueError: in one line naming the file (unreadable, truncated, not an image).
    """
    from PIL import Image, ImageOps

    try:
        with Image.open(path) as im:
            im = ImageOps.exif_transpose(im)
            if im.mode.startswith("I"):  # 16-bit (I;16*) or 32-bit integer grey
                grey = np.clip(np.asarray(im, dtype=np.float64) / 257.0, 0, 255).round().astype(np.uint8)
                return np.ascontiguousarray(np.repeat(grey[..., None], 3, axis=2))
            return np.ascontiguousarray(np.asarray(im.convert("RGB")))
    except Exception as err:  # PIL raises OSError, SyntaxError, ValueError, DecompressionBombError, ...
        raise ValueError(f"{path}: cannot read this image ({type(err).__name__}: {err})") from None


#: A photo's shorter side when its folder is archived: enough for a 128² crop at ``min_scale`` 0.2 (the paper
#: preset; :meth:`BackgroundSource._photos_for` would downscale a larger one in every worker); larger photos are
#: downscaled once at archiving.
ARCHIVE_SHORT_SIDE = 640
#: Photos with a shorter side below this are skipped at archiving (a random crop needs room).
MIN_PHOTO_SIDE = 16


def _cache_root(cache: str | Path | None) -> Path:
    if cache:
        return Path(cache)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rbpf" / "backgrounds"


def _subset(files: list[Path], limit: int | None) -> list[Path]:
    """``limit`` files spread evenly over the sorted list (all of them when None): a VOC subset spans every
    year, not only the first names."""
    if limit is None or int(limit) >= len(files):
        return files
    if int(limit) < 1:
        raise ValueError(f"backgrounds.limit must be >= 1 or null, got {limit}")
    return [files[int(i)] for i in np.linspace(0, len(files) - 1, int(limit)).round()]


class PhotoArchive(Sequence):
    """The photos of a folder decoded once into one uint8 file that every worker memory-maps: the operating
    system's page cache holds them once, however many processes train (PASCAL VOC's 17k photos are ~10 GB
    decoded; a copy per loader worker would not fit).

    :meth:`build` lists ``folder`` recursively (sorted, ``limit`` spread evenly), decodes each photo with
    :func:`read_photo` (downscaled to :data:`ARCHIVE_SHORT_SIDE`), skips an unreadable or tiny one with a
    warning naming it, and writes ``<cache>/<key>.u8`` + ``<key>.json``; ``key`` hashes the folder, its file
    names, sizes and times, and the settings, so an archive is rebuilt when the folder changes and reused
    otherwise. Items are read-only ``(H, W, 3)`` uint8 views.
    """

    def __init__(self, data: Path, index: dict) -> None:
        self.path, self.index = Path(data), index
        self._data = np.memmap(self.path, dtype=np.uint8, mode="r") if index["shapes"] else np.zeros(0, np.uint8)

    def __len__(self) -> int:
        return len(self.index["shapes"])

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        h, w = self.index["shapes"][i]
        start = self.index["offsets"][i]
        return self._data[start : start + h * w * 3].reshape(h, w, 3)

    @property
    def skipped(self) -> list[list[str]]:
        """``[file, reason]`` of every file left out."""
        return self.index["skipped"]

    @staticmethod
    def key(folder: str | Path, limit: int | None = None) -> tuple[str, list[Path], list[tuple]]:
        """The archive key of ``folder`` (its files' names, sizes and times, and the settings), its files and
        their ``(name, size, mtime_ns)``: what the training key holds of a background folder, so adding photos
        trains anew.

        Raises:
            FileNotFoundError: no such folder, or no image files in it.
        """
        import hashlib
        import json

        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"background folder not found: {folder} (data.backgrounds.folder)")
        files = _subset(sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in _EXTENSIONS), limit)
        if not files:
            raise FileNotFoundError(f"background folder {folder} holds no images ({', '.join(sorted(_EXTENSIONS))})")
        stats = [(str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns) for p in files]
        key = hashlib.sha256(json.dumps([str(folder.resolve()), stats, ARCHIVE_SHORT_SIDE, MIN_PHOTO_SIDE, 1])
                             .encode()).hexdigest()[:24]
        return key, files, stats

    @classmethod
    def build(cls, folder: str | Path, limit: int | None = None, cache: str | Path | None = None) -> "PhotoArchive":
        """The archive of ``folder`` (built now unless one of the same key exists).

        Raises:
            FileNotFoundError: no such folder, no image files in it, or none readable.
        """
        import json
        import logging

        from rbpf.io import atomic_path, write_json

        log = logging.getLogger(__name__)
        folder = Path(folder)
        key, files, stats = cls.key(folder, limit)
        root = _cache_root(cache)
        data, meta = root / f"{key}.u8", root / f"{key}.json"
        if data.is_file() and meta.is_file():
            try:
                return cls(data, json.loads(meta.read_text()))
            except (ValueError, OSError, KeyError, TypeError) as err:  # damaged (e.g. a kill mid-write): rebuild
                log.warning("background archive %s is unreadable (%s); building it again", meta, type(err).__name__)
        log.info("archiving %d background photos of %s into %s (once)", len(files), folder, data)
        names, shapes, offsets, skipped, offset = [], [], [], [], 0
        with atomic_path(data) as tmp, tmp.open("wb") as out:
            for path, (name, *_) in zip(files, stats):
                try:
                    img = read_photo(path)
                except ValueError as err:
                    skipped.append([name, str(err).split(": ", 1)[-1]])
                    continue
                h, w = img.shape[:2]
                if min(h, w) < MIN_PHOTO_SIDE:
                    skipped.append([name, f"{w}x{h} is smaller than {MIN_PHOTO_SIDE} px"])
                    continue
                f = ARCHIVE_SHORT_SIDE / min(h, w)
                if f < 1.0:
                    img = cv2.resize(img, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)
                out.write(np.ascontiguousarray(img).tobytes())
                names.append(name)
                shapes.append(list(img.shape[:2]))
                offsets.append(offset)
                offset += img.size
        for name, reason in skipped:
            log.warning("background photo %s skipped: %s", folder / name, reason)
        if not shapes:
            data.unlink(missing_ok=True)
            raise FileNotFoundError(f"background folder {folder}: none of its {len(files)} images is readable "
                                    f"(first: {skipped[0][0]}: {skipped[0][1]})")
        index = {"folder": str(folder), "files": names, "shapes": shapes, "offsets": offsets, "skipped": skipped}
        write_json(meta, index)
        return cls(data, index)


def folder_photos(folder: str | Path, limit: int | None = None, cache: str | Path | None = None) -> PhotoArchive:
    """The images of ``folder`` (recursively, sorted; ``limit`` spread evenly over them) as a
    :class:`PhotoArchive` of RGB uint8 photos (decoded once, memory-mapped)."""
    return PhotoArchive.build(folder, limit, cache)


# -- procedural families ---------------------------------------------------------------------------------
def _colours(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random RGB colours in [0, 255], a third of them near-grey (real scenes are mostly unsaturated)."""
    c = rng.uniform(0, 255, (n, 3))
    grey = rng.random(n) < 1 / 3
    c[grey] = c[grey].mean(axis=1, keepdims=True) + rng.normal(0, 8, (int(grey.sum()), 3))
    return np.clip(c, 0, 255)


def _blend(field: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """Per-pixel mix of two colours by ``field`` in [0, 1]. Shape: (H, W) → (H, W, 3) float32"""
    f = field[..., None].astype(np.float32)
    return c0.astype(np.float32) * (1 - f) + c1.astype(np.float32) * f


def _normalise(x: np.ndarray) -> np.ndarray:
    lo, hi = float(x.min()), float(x.max())
    return (x - lo) / (hi - lo) if hi > lo else np.zeros_like(x)


def _noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w, 3), np.float32)
    octaves = int(rng.integers(2, 6))
    base = rng.uniform(2, 8)
    for o in range(octaves):
        cells = max(2, int(base * 2**o))
        grid = rng.normal(size=(cells, cells, 3)).astype(np.float32)
        out += cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC) * rng.uniform(0.3, 1.0) / (1.6**o)
    out = _normalise(out)
    if rng.random() < 0.5:  # two-colour version
        return _blend(out.mean(axis=2), *_colours(rng, 2))
    return out * 255


def _canvas(rng: np.random.Generator, h: int, w: int, n_min: int, n_max: int) -> tuple[np.ndarray, list]:
    """A flat canvas of a random colour and the colours (as cv2 tuples) of ``n_min..n_max`` things on it."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = _colours(rng, 1)[0]
    return img, [tuple(float(c) for c in colour) for colour in _colours(rng, int(rng.integers(n_min, n_max)))]


def _shapes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    img, colours = _canvas(rng, h, w, 4, 30)
    s = max(h, w)
    for colour in colours:
        kind = rng.integers(3)
        cx, cy = int(rng.integers(-s // 8, w + s // 8)), int(rng.integers(-s // 8, h + s // 8))
        r = int(rng.uniform(0.03, 0.35) * s)
        if kind == 0:
            cv2.rectangle(img, (cx - r, cy - r // 2), (cx + r, cy + int(rng.uniform(0.3, 1.0) * r)), colour, -1)
        elif kind == 1:
            cv2.ellipse(img, (cx, cy), (r, max(1, int(r * rng.uniform(0.2, 1.0)))), float(rng.uniform(0, 180)),
                        0, 360, colour, -1)
        else:
            pts = (np.array([cx, cy]) + rng.uniform(-r, r, (int(rng.integers(3, 7)), 2))).astype(np.int32)
            cv2.fillPoly(img, [pts], colour)
    return img.astype(np.float32)


def _lines(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    img, colours = _canvas(rng, h, w, 5, 40)
    s = max(h, w)
    for colour in colours:
        thickness = max(1, int(rng.uniform(0.003, 0.04) * s))
        pts = rng.uniform(-0.2, 1.2, (int(rng.integers(2, 5)), 2)) * [w, h]
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, thickness, lineType=cv2.LINE_AA)
    return img.astype(np.float32)


def _coords(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    s = float(max(h, w))
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    return x / s, y / s


def _gradient(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    x, y = _coords(h, w)
    if rng.random() < 0.5:
        a = rng.uniform(0, 2 * np.pi)
        f = x * np.cos(a) + y * np.sin(a)
    else:
        f = np.hypot(x - rng.uniform(0, 1), y - rng.uniform(0, 1))
    out = _blend(_normalise(f), *_colours(rng, 2))
    return out + rng.normal(0, rng.uniform(0, 6), out.shape).astype(np.float32)


def _stripes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    x, y = _coords(h, w)
    a = rng.uniform(0, np.pi)
    period = rng.uniform(0.02, 0.3)
    phase = np.sin(2 * np.pi * (x * np.cos(a) + y * np.sin(a)) / period + rng.uniform(0, 2 * np.pi))
    f = (phase > rng.uniform(-0.5, 0.5)).astype(np.float32) if rng.random() < 0.5 else 0.5 * (phase + 1)
    return _blend(f, *_colours(rng, 2))


def _grain(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    small = (max(8, w // 2), max(8, h // 2))
    field = rng.normal(size=(small[1], small[0])).astype(np.float32)
    length = int(rng.uniform(0.1, 0.6) * max(small)) | 1
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2] = 1.0
    rot = cv2.getRotationMatrix2D((length / 2 - 0.5, length / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
    kernel = cv2.warpAffine(kernel, rot, (length, length))
    field = cv2.filter2D(field, -1, kernel / max(kernel.sum(), 1e-6), borderType=cv2.BORDER_REFLECT)
    field = cv2.resize(_normalise(field), (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:  # planks: periodic bands across the grain
        x, y = _coords(h, w)
        band = np.floor((x + rng.uniform(0, 1)) / rng.uniform(0.1, 0.4))
        field = np.clip(field + 0.25 * ((band % 2) - 0.5), 0, 1)
    return _blend(field, *_colours(rng, 2))


def _cells(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    n = int(rng.integers(6, 80))
    seeds = rng.uniform(0, 1, (n, 2)).astype(np.float32) * [w, h]
    x, y = np.mgrid[0:h, 0:w]
    small = 4  # nearest seed on a coarse grid, upsampled: cheap and blocky enough at any size
    xs, ys = x[::small, ::small].astype(np.float32), y[::small, ::small].astype(np.float32)
    d = (xs[..., None] - seeds[:, 0]) ** 2 + (ys[..., None] - seeds[:, 1]) ** 2
    label = d.argmin(axis=-1)
    colours = _colours(rng, n).astype(np.float32)
    img = cv2.resize(colours[label], (w, h), interpolation=cv2.INTER_NEAREST)
    return img + rng.normal(0, rng.uniform(0, 8), img.shape).astype(np.float32)


def _checker(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    x, y = _coords(h, w)
    a = rng.uniform(0, np.pi / 2)
    period = rng.uniform(0.03, 0.25)
    u, v = (x * np.cos(a) + y * np.sin(a)) / period, (-x * np.sin(a) + y * np.cos(a)) / period
    f = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    return _blend(f, *_colours(rng, 2))


#: The procedural families by name.
FAMILIES: dict[str, Callable[[np.random.Generator, int, int], np.ndarray]] = {
    "noise": _noise, "shapes": _shapes, "lines": _lines, "gradient": _gradient, "stripes": _stripes,
    "checker": _checker, "grain": _grain, "cells": _cells}
TRAIN_FAMILIES = ("noise", "shapes", "lines", "gradient", "stripes", "checker")
HELDOUT_FAMILIES = ("grain", "cells")


def procedural_background(rng: np.random.Generator, family: str, height: int, width: int | None = None) -> np.ndarray:
    """One background of a procedural family (see :data:`FAMILIES`).

    Shape: → (height, width, 3) uint8
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown background family {family!r}; expected one of {sorted(FAMILIES)}")
    width = height if width is None else width
    return np.clip(FAMILIES[family](rng, int(height), int(width)), 0, 255).astype(np.uint8)


class BackgroundSource:
    """Random backgrounds: with probability ``procedural_prob`` a procedural family (uniform over
    ``families``), else a photo crop (random square-ish crop of random scale, flips); then a random
    per-channel gain.

    Args:
        photos: RGB uint8 images (see :func:`packaged_photos`, :func:`folder_photos`); may be empty when
            ``procedural_prob`` is 1.
        min_scale: smallest crop side as a fraction of the photo's shorter side.
        colour_jitter: max relative change of per-channel gain.
        families: procedural families to draw from.
        procedural_prob: share of procedural backgrounds.

    Shape: sample(rng, size) → (size, size, 3) uint8
    """

    def __init__(self, photos: Sequence[np.ndarray], min_scale: float = 0.2, colour_jitter: float = 0.3,
                 families: Sequence[str] = (), procedural_prob: float = 0.0) -> None:
        families = tuple(families)
        unknown = sorted(set(families) - set(FAMILIES))
        if unknown:
            raise ValueError(f"backgrounds.families: unknown {unknown}; expected a subset of {sorted(FAMILIES)}")
        if not 0 <= procedural_prob <= 1:
            raise ValueError(f"backgrounds.procedural_prob must be in [0, 1], got {procedural_prob}")
        if procedural_prob > 0 and not families:
            raise ValueError("backgrounds.procedural_prob > 0 needs at least one entry in backgrounds.families")
        if procedural_prob < 1 and not photos:
            raise ValueError("BackgroundSource needs at least one photo unless backgrounds.procedural_prob is 1")
        if not 0 < min_scale <= 1:
            raise ValueError(f"backgrounds.min_scale must be in (0, 1], got {min_scale}")
        self.photos_source = photos
        self.photos, self.min_scale, self.colour_jitter = list(photos), float(min_scale), float(colour_jitter)
        self.families, self.procedural_prob = families, float(procedural_prob)
        self._scaled: dict[int, list[np.ndarray]] = {}

    @classmethod
    def from_config(cls, folder: str | None = None, limit: int | None = None, photos: str = "train",
                    cache: str | None = None, **kwargs) -> "BackgroundSource":
        """``folder`` of images when given (a :class:`PhotoArchive` in ``cache``, default
        ``~/.cache/rbpf/backgrounds``), else the bundled photos of split ``photos`` (``'train'``,
        ``'heldout'``, ``'all'``, or ``'none'`` for procedural backgrounds only)."""
        if folder:
            images = folder_photos(folder, limit, cache)
        else:
            images = [] if photos == "none" else packaged_photos(photos)
        return cls(images, **kwargs)

    @classmethod
    def heldout(cls, procedural_prob: float = 0.5, **kwargs) -> "BackgroundSource":
        """Only what training never sees: the held-out photos and the held-out procedural families."""
        return cls(packaged_photos("heldout"), families=HELDOUT_FAMILIES, procedural_prob=procedural_prob,
                   **kwargs)

    def sample(self, rng: np.random.Generator, size: int, width: int | None = None) -> np.ndarray:
        """One background of ``size`` × ``width`` (square when ``width`` is None)."""
        width = size if width is None else int(width)
        if self.families and rng.random() < self.procedural_prob:
            img = procedural_background(rng, self.families[int(rng.integers(len(self.families)))], size, width)
        else:
            img = self._photo(rng, size, width)
        gain = 1.0 + rng.uniform(-self.colour_jitter, self.colour_jitter, size=3)
        return np.clip(img.astype(np.float32) * gain.astype(np.float32), 0, 255).astype(np.uint8)

    def _photos_for(self, side: int) -> list[np.ndarray]:
        """The photos downscaled (once per output side) so that the smallest crop is still >= ``side``
        pixels: crops then resize from a few hundred pixels instead of the full photo."""
        if isinstance(self.photos_source, PhotoArchive):  # memory-mapped, already at ARCHIVE_SHORT_SIDE: a copy
            return self.photos                           # per worker is what the archive avoids; crops resize
        if side not in self._scaled:
            out = []
            for img in self.photos:
                f = min(1.0, side / (self.min_scale * min(img.shape[:2])))
                out.append(img if f >= 1.0 else cv2.resize(img, (max(2, round(img.shape[1] * f)),
                                                                 max(2, round(img.shape[0] * f))),
                                                           interpolation=cv2.INTER_AREA))
            self._scaled[side] = out
        return self._scaled[side]

    def _photo(self, rng: np.random.Generator, height: int, width: int) -> np.ndarray:
        img = self._photos_for(max(height, width))[int(rng.integers(len(self.photos)))]
        h, w = img.shape[:2]
        aspect = width / height
        side = max(int(round(min(h, w / aspect) * rng.uniform(self.min_scale, 1.0))), 2)
        ch, cw = side, max(int(round(side * aspect)), 2)
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        crop = img[y0 : y0 + ch, x0 : x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        if rng.random() < 0.5:
            crop = crop[::-1]
        interp = cv2.INTER_AREA if ch > height else cv2.INTER_LINEAR
        return cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=interp)
