"""Online domain-randomised training pairs for the Augmented Auto-Encoder, rendered on the fly.

Each sample: a rotation uniform on SO(3) with the object origin at T0 = (0, 0, z0) of the canonical view.
The *input* is rendered with jittered intrinsics (the crop shifted by up to ±``shift_px`` pixels at 128²,
scaled proportionally at other sizes, and zoomed by 0.975–1.025), random lights, ``n_distractors``
procedural occluders placed in front, and a background photo; then, per batch, kornia colour jitter,
Gaussian noise and blur. The *target* is the same rotation in the canonical view: canonical lights, black
background, no occluders, centred.

Convention:
    Images are float32 ``(B, 3, S, S)`` in [0, 1]. Every worker of every rank draws from its own
    ``numpy.random.SeedSequence([seed, rank, worker_id])``, so streams are deterministic and distinct.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from datamodules.backgrounds import BackgroundSource
from rbpf.camera import Intrinsics
from rbpf.codebook import CanonicalView, to_tensor_images
from rbpf.rotations import quaternion_to_matrix

__all__ = ["AugmentConfig", "SampleParams", "PairRenderer", "AEPairStream", "RenderAEDataModule",
           "batch_augment", "benchmark_stream"]


@dataclass
class AugmentConfig:
    """Domain-randomisation settings (see the module docstring).

    Args:
        shift_px: max crop shift in pixels at 128² (scaled with the image size).
        scale_range: crop zoom range.
        n_distractors: occluders per sample.
        distractor_pool: distinct occluder meshes per worker (reused; a new mesh costs an upload).
        distractor_depth: occluder depth range as fractions of z0 (in front of the object).
        distractor_spread: occluder centres uniform within ± this fraction of the half image.
        n_lights: random lights per sample (1..n_lights).
        ambient_range: ambient light range.
        background_prob: share of samples with a photo background (the rest black).
        brightness, contrast, saturation, hue: kornia ColorJitter strengths.
        jitter_prob: probability of colour jitter per image.
        noise_std, noise_prob: Gaussian noise.
        blur_prob, blur_sigma: Gaussian blur (5×5 kernel).
    """

    shift_px: float = 5.0
    scale_range: tuple = (0.975, 1.025)
    n_distractors: int = 3
    distractor_pool: int = 24
    distractor_depth: tuple = (0.7, 0.95)
    distractor_spread: float = 1.5
    n_lights: int = 2
    ambient_range: tuple = (0.1, 0.5)
    background_prob: float = 1.0
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    jitter_prob: float = 0.8
    noise_std: float = 0.03
    noise_prob: float = 0.5
    blur_prob: float = 0.3
    blur_sigma: tuple = (0.1, 1.2)


@dataclass
class SampleParams:
    """Everything random about one training pair.

    Shape: rotation (3, 3); distractor_poses (n, 4, 4); background (S, S, 3) uint8 or None
    """

    rotation: np.ndarray
    input_intrinsics: Intrinsics
    shift: tuple
    scale: float
    lights: list
    ambient: float
    distractor_ids: list
    distractor_poses: np.ndarray
    background: np.ndarray | None


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = torch.from_numpy(rng.normal(size=4))
    return quaternion_to_matrix(q).numpy()


class PairRenderer:
    """Renders (input, target) pairs; owns a lazily created :class:`rbpf.render.Renderer` (one per process).

    Args:
        obj: target :class:`rbpf.objects.ObjectModel`.
        view: canonical view.
        augment: :class:`AugmentConfig`.
        backgrounds: background source (None → no photos).
        rng: generator for the distractor pool.
    """

    def __init__(self, obj, view: CanonicalView, augment: AugmentConfig, backgrounds: BackgroundSource | None,
                 rng: np.random.Generator) -> None:
        from rbpf.objects import distractor_objects

        self.obj, self.view, self.aug, self.backgrounds = obj, view, augment, backgrounds
        self.distractors = distractor_objects(rng, augment.distractor_pool) if augment.n_distractors else []
        self._renderer = None

    @property
    def renderer(self):
        if self._renderer is None:
            from rbpf.render import Renderer

            self._renderer = Renderer(self.view.size, self.view.size)
        return self._renderer

    def sample_params(self, rng: np.random.Generator) -> SampleParams:
        """Draw one sample's random parameters."""
        from rbpf.render import random_lights

        a, v, S = self.aug, self.view, self.view.size
        shift_max = a.shift_px * S / 128.0
        dx, dy = rng.uniform(-shift_max, shift_max, 2)
        scale = float(rng.uniform(*a.scale_range))
        c, half = (S - 1) / 2, S / (2.0 * scale)  # image centre; the full image is the box [-0.5, S - 0.5]
        box = (c + dx - half, c + dy - half, c + dx + half, c + dy + half)
        K_in = v.intrinsics.crop(box, S)
        poses, ids = [], []
        for _ in range(a.n_distractors):
            ids.append(int(rng.integers(len(self.distractors))))
            z = v.z0 * rng.uniform(*a.distractor_depth)
            uv = (S / 2) * a.distractor_spread * rng.uniform(-1, 1, 2)  # offset from the centre, pixels
            T = np.eye(4)
            T[:3, :3] = _random_rotation(rng)
            T[:3, 3] = (uv[0] * z / v.focal, uv[1] * z / v.focal, z)
            poses.append(T)
        background = None
        if self.backgrounds is not None and rng.random() < a.background_prob:
            background = self.backgrounds.sample(rng, S)
        return SampleParams(
            rotation=_random_rotation(rng), input_intrinsics=K_in, shift=(float(dx), float(dy)), scale=scale,
            lights=random_lights(rng, int(rng.integers(1, a.n_lights + 1))),
            ambient=float(rng.uniform(*a.ambient_range)), distractor_ids=ids,
            distractor_poses=np.stack(poses) if poses else np.zeros((0, 4, 4)), background=background,
        )

    def target_pose(self, params: SampleParams) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = params.rotation, self.view.t0
        return T

    def render_pair(self, params: SampleParams) -> tuple[np.ndarray, np.ndarray]:
        """Input (augmented scene, before batch colour augmentation) and clean target.

        Shape: → (S, S, 3) uint8 each
        """
        T = self.target_pose(params)
        scene = [(self.obj, T)] + [(self.distractors[i], P) for i, P in zip(params.distractor_ids,
                                                                             params.distractor_poses)]
        inp = self.renderer.render(scene, params.input_intrinsics, lights=params.lights, ambient=params.ambient,
                                   background=params.background).color
        target = self.renderer.render([(self.obj, T)], self.view.intrinsics).color
        return inp, target


def batch_augment(images: Tensor, aug: AugmentConfig, seed: int) -> Tensor:
    """kornia colour jitter (HSV), Gaussian noise and blur on a whole batch, seeded without touching the
    global RNG state.

    Shape: (B, 3, S, S) in [0, 1] → (B, 3, S, S) in [0, 1]
    """
    import kornia.augmentation as K

    ops = [K.ColorJitter(aug.brightness, aug.contrast, aug.saturation, aug.hue, p=aug.jitter_prob)]
    if aug.blur_prob > 0:
        ops.append(K.RandomGaussianBlur((5, 5), tuple(aug.blur_sigma), p=aug.blur_prob))
    if aug.noise_prob > 0 and aug.noise_std > 0:
        ops.append(K.RandomGaussianNoise(std=aug.noise_std, p=aug.noise_prob))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        out = K.AugmentationSequential(*ops)(images)
    return out.clamp_(0.0, 1.0)


class AEPairStream(IterableDataset):
    """An endless (or ``n_batches``-long) stream of whole batches ``(input, target)``.

    Use with ``DataLoader(stream, batch_size=None)``. The renderer is created inside each worker.

    Args:
        obj, view, augment: see :class:`PairRenderer`.
        background_spec: kwargs of :meth:`BackgroundSource.from_config` (None → no photos).
        batch_size: images per batch.
        seed, rank: stream identity (combined with the worker id).
        n_batches: finite length (a fixed held-out set when set), None → endless.

    Shape: yields (B, 3, S, S) float32, (B, 3, S, S) float32
    """

    def __init__(self, obj, view: CanonicalView, augment: AugmentConfig, background_spec: dict | None,
                 batch_size: int, seed: int, rank: int = 0, n_batches: int | None = None) -> None:
        super().__init__()
        self.obj, self.view, self.augment, self.background_spec = obj, view, augment, background_spec
        self.batch_size, self.seed, self.rank, self.n_batches = int(batch_size), int(seed), int(rank), n_batches

    def pair_renderer(self, worker_id: int = 0) -> tuple[PairRenderer, np.random.Generator]:
        """A :class:`PairRenderer` and sample generator for one worker of this stream."""
        ss = np.random.SeedSequence([self.seed, self.rank, worker_id])
        pool_rng, rng = (np.random.default_rng(s) for s in ss.spawn(2))
        bgs = BackgroundSource.from_config(**self.background_spec) if self.background_spec is not None else None
        return PairRenderer(self.obj, self.view, self.augment, bgs, pool_rng), rng

    def __iter__(self):
        info = get_worker_info()
        worker_id, n_workers = (info.id, info.num_workers) if info is not None else (0, 1)
        pr, rng = self.pair_renderer(worker_id)
        count = None if self.n_batches is None else len(range(worker_id, self.n_batches, n_workers))
        produced = 0
        while count is None or produced < count:
            pairs = [pr.render_pair(pr.sample_params(rng)) for _ in range(self.batch_size)]
            inp = to_tensor_images(np.stack([p[0] for p in pairs]))
            target = to_tensor_images(np.stack([p[1] for p in pairs]))
            yield batch_augment(inp, self.augment, int(rng.integers(2**62))), target
            produced += 1


def benchmark_stream(stream: AEPairStream, n_batches: int = 5) -> dict:
    """Samples per second of one worker (render + augment), after one warm-up batch."""
    it = iter(stream)
    next(it)
    t = time.perf_counter()
    for _ in range(n_batches):
        next(it)
    dt = time.perf_counter() - t
    return {"samples_per_s": n_batches * stream.batch_size / dt, "batch_size": stream.batch_size,
            "n_batches": n_batches, "size": stream.view.size}


class RenderAEDataModule(pl.LightningDataModule):
    """Lightning DataModule: endless training stream + a fixed held-out stream, one renderer per worker.

    Args:
        obj: :class:`rbpf.objects.ObjectModel`.
        view: :class:`rbpf.codebook.CanonicalView`.
        augment: :class:`AugmentConfig` or a mapping of its fields.
        backgrounds: kwargs for :meth:`BackgroundSource.from_config` (``folder``, ``limit``, ``min_scale``,
            ``colour_jitter``); None → black backgrounds.
        batch_size, num_workers, seed: loader settings; the held-out stream uses ``seed + val_seed_offset``.
        val_batches: held-out batches (fixed across validations).
        mp_context: multiprocessing start method for workers (``spawn``; ``fork`` is faster to start but
            hangs when the parent process already holds a GL context).
    """

    def __init__(self, obj, view: CanonicalView, augment, backgrounds: dict | None, batch_size: int,
                 num_workers: int = 0, seed: int = 0, val_batches: int = 2, val_seed_offset: int = 100_000,
                 mp_context: str = "spawn") -> None:
        super().__init__()
        self.obj, self.view = obj, view
        self.augment = augment if isinstance(augment, AugmentConfig) else AugmentConfig(**dict(augment))
        self.backgrounds = None if backgrounds is None else dict(backgrounds)
        self.batch_size, self.num_workers, self.seed = int(batch_size), int(num_workers), int(seed)
        self.val_batches, self.val_seed_offset, self.mp_context = int(val_batches), int(val_seed_offset), mp_context

    def _rank(self) -> int:
        return int(self.trainer.global_rank) if self.trainer is not None else 0

    def train_stream(self) -> AEPairStream:
        return AEPairStream(self.obj, self.view, self.augment, self.backgrounds, self.batch_size, self.seed,
                            self._rank())

    def val_stream(self) -> AEPairStream:
        return AEPairStream(self.obj, self.view, self.augment, self.backgrounds, self.batch_size,
                            self.seed + self.val_seed_offset, self._rank(), n_batches=self.val_batches)

    def _loader(self, stream: AEPairStream, workers: int) -> DataLoader:
        kw = {"multiprocessing_context": self.mp_context, "persistent_workers": True} if workers else {}
        return DataLoader(stream, batch_size=None, num_workers=workers, **kw)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_stream(), self.num_workers)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_stream(), min(self.num_workers, self.val_batches))
