"""Background photos for domain-randomised auto-encoder training: a folder of images (e.g. COCO) or, by
default, the real photographs bundled with scikit-image (no download at run time).

Convention:
    Images are uint8 RGB numpy arrays ``(H, W, 3)``. Randomness only through the ``numpy.random.Generator``
    passed in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["BackgroundSource", "packaged_photos", "folder_photos"]

# Files shipped inside the scikit-image wheel (skimage/data/); those needing a pooch download are left out.
_COLOUR = ["astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg", "hubble_deep_field.jpg", "retina.jpg",
           "motorcycle_left.png", "motorcycle_right.png", "ihc.png", "color.png"]
_GREY = ["brick.png", "grass.png", "gravel.png", "camera.png", "moon.png", "coins.png", "page.png", "text.png",
         "cell.png", "clock_motion.png"]
_EXTENSIONS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def _as_rgb(img: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = (np.clip(img.astype(np.float64) / max(float(img.max()), 1e-12), 0, 1) * 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"background image {name} has unsupported shape {img.shape}")
    return np.ascontiguousarray(img[..., :3])


def packaged_photos() -> list[np.ndarray]:
    """The real photos bundled with scikit-image (colour ones, then grey textures), as RGB uint8."""
    import imageio.v3 as iio
    import skimage

    root = Path(skimage.__file__).parent / "data"
    photos = [_as_rgb(iio.imread(root / n), n) for n in _COLOUR + _GREY if (root / n).is_file()]
    if not photos:
        raise FileNotFoundError(f"no bundled scikit-image photos found under {root}")
    return photos


def folder_photos(folder: str | Path, limit: int | None = None) -> list[np.ndarray]:
    """All images in ``folder`` (recursively, sorted; at most ``limit``), as RGB uint8."""
    import imageio.v3 as iio

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"background folder not found: {folder}")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in _EXTENSIONS)[:limit]
    if not files:
        raise FileNotFoundError(f"background folder {folder} holds no images ({', '.join(sorted(_EXTENSIONS))})")
    return [_as_rgb(iio.imread(p), str(p)) for p in files]


class BackgroundSource:
    """Random background crops: photo, random square-ish crop of random scale, flips, colour changes.

    Args:
        photos: RGB uint8 images (see :func:`packaged_photos`, :func:`folder_photos`).
        min_scale: smallest crop side as a fraction of the photo's shorter side.
        colour_jitter: max relative change of per-channel gain (also random grey-to-colour tint).

    Shape: sample(rng, size) → (size, size, 3) uint8
    """

    def __init__(self, photos: list[np.ndarray], min_scale: float = 0.2, colour_jitter: float = 0.3) -> None:
        if not photos:
            raise ValueError("BackgroundSource needs at least one photo")
        if not 0 < min_scale <= 1:
            raise ValueError(f"background min_scale must be in (0, 1], got {min_scale}")
        self.photos, self.min_scale, self.colour_jitter = photos, float(min_scale), float(colour_jitter)

    @classmethod
    def from_config(cls, folder: str | None = None, limit: int | None = None, **kwargs) -> "BackgroundSource":
        """``folder`` of images when given, else the bundled scikit-image photos."""
        return cls(folder_photos(folder, limit) if folder else packaged_photos(), **kwargs)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        import cv2

        img = self.photos[int(rng.integers(len(self.photos)))]
        h, w = img.shape[:2]
        side = int(round(min(h, w) * rng.uniform(self.min_scale, 1.0)))
        side = max(side, 2)
        y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
        crop = img[y0 : y0 + side, x0 : x0 + side]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        if rng.random() < 0.5:
            crop = crop[::-1]
        crop = cv2.resize(np.ascontiguousarray(crop), (size, size), interpolation=cv2.INTER_AREA)
        gain = 1.0 + rng.uniform(-self.colour_jitter, self.colour_jitter, size=3)
        return np.clip(crop.astype(np.float32) * gain.astype(np.float32), 0, 255).astype(np.uint8)
