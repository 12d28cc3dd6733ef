"""The Lightning DataModule of auto-encoder training: an endless training stream and a fixed held-out stream of
:class:`datamodules.ae_stream.AEPairStream` (what is rendered and composed, and how it is seeded, is described
there), one renderer per DataLoader worker."""

from __future__ import annotations

import logging

import lightning.pytorch as pl
from torch.utils.data import DataLoader

from datamodules.ae_stream import AEPairStream, AugmentConfig
from datamodules.backgrounds import folder_photos
from rbpf.codebook import CanonicalView

__all__ = ["RenderAEDataModule"]

log = logging.getLogger(__name__)


class RenderAEDataModule(pl.LightningDataModule):
    """Lightning DataModule: endless training stream + a fixed held-out stream, one renderer per worker.

    Args:
        obj: :class:`rbpf.objects.ObjectModel`.
        view: :class:`rbpf.codebook.CanonicalView`.
        augment: :class:`AugmentConfig` or a mapping of its fields.
        backgrounds: kwargs for :meth:`BackgroundSource.from_config` (``folder``, ``limit``, ``min_scale``,
            ``colour_jitter``); None → black backgrounds.
        batch_size, num_workers, seed: loader settings; the held-out stream uses ``seed + val_seed_offset``.
        val_batches: held-out batches (fixed across validations; always rendered afresh, no pools).
        mp_context: multiprocessing start method for workers (``spawn``; ``fork`` is faster to start but
            hangs when the parent process already holds a GL context).
        pool_size, pool_refresh: sample pool of the training stream (see :class:`AEPairStream`).
    """

    def __init__(self, obj, view: CanonicalView, augment, backgrounds: dict | None, batch_size: int,
                 num_workers: int = 0, seed: int = 0, val_batches: int = 2, val_seed_offset: int = 100_000,
                 mp_context: str = "spawn", pool_size: int | None = None, pool_refresh: int | None = None) -> None:
        super().__init__()
        self.obj, self.view = obj, view
        self.augment = augment if isinstance(augment, AugmentConfig) else AugmentConfig(**dict(augment))
        self.backgrounds = None if backgrounds is None else dict(backgrounds)
        self.batch_size, self.num_workers, self.seed = int(batch_size), int(num_workers), int(seed)
        self.val_batches, self.val_seed_offset, self.mp_context = int(val_batches), int(val_seed_offset), mp_context
        self.pool_size, self.pool_refresh = pool_size, pool_refresh
        self.train_stream()  # validates the pool settings now
        if self.backgrounds and self.backgrounds.get("folder"):  # archived here, once: the workers memory-map it
            archive = folder_photos(self.backgrounds["folder"], self.backgrounds.get("limit"),
                                    self.backgrounds.get("cache"))
            log.info("backgrounds: %d photos of %s (%d skipped), archive %s", len(archive),
                     self.backgrounds["folder"], len(archive.skipped), archive.path)

    def _rank(self) -> int:
        return int(self.trainer.global_rank) if self.trainer is not None else 0

    #: Global step a resumed training starts from (set by the trainer): the training stream then draws new
    #: samples instead of replaying those of steps 0, 1, … (the stream cannot be fast-forwarded exactly).
    resume_step: int = 0

    def train_stream(self) -> AEPairStream:
        seed = self.seed if not self.resume_step else self.seed + 1_000_003 * int(self.resume_step)
        return AEPairStream(self.obj, self.view, self.augment, self.backgrounds, self.batch_size, seed,
                            self._rank(), pool_size=self.pool_size, pool_refresh=self.pool_refresh)

    def val_stream(self) -> AEPairStream:
        val_aug = AugmentConfig(**{**self.augment.__dict__, "sprite_pool": None})
        return AEPairStream(self.obj, self.view, val_aug, self.backgrounds, self.batch_size,
                            self.seed + self.val_seed_offset, self._rank(), n_batches=self.val_batches)

    def _loader(self, stream: AEPairStream, workers: int) -> DataLoader:
        kw = {"multiprocessing_context": self.mp_context, "persistent_workers": True} if workers else {}
        return DataLoader(stream, batch_size=None, num_workers=workers, **kw)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_stream(), self.num_workers)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_stream(), min(self.num_workers, self.val_batches))
