"""LightningModule of the Augmented Auto-Encoder: top-k L2 training, held-out validation, image grids.

Convention:
    Batches are ``(input, target)`` float ``(B, 3, S, S)`` in [0, 1] (see datamodules.render_ae). Image grids
    are rows of ``input | target | reconstruction`` triplets.
"""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor

from rbpf.autoencoder import AutoEncoder, topk_l2_loss

__all__ = ["AAEModule", "image_grid"]


def image_grid(inp: Tensor, target: Tensor, recon: Tensor, n: int = 8) -> np.ndarray:
    """``n`` rows of ``input | target | reconstruction``.

    Shape: (B, 3, S, S) each → (n·S, 3·S, 3) uint8
    """
    n = min(n, inp.shape[0])
    rows = torch.cat([torch.cat((inp[i], target[i], recon[i]), dim=2) for i in range(n)], dim=1)
    return (rows.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)


class AAEModule(pl.LightningModule):
    """Trains :class:`rbpf.autoencoder.AutoEncoder` with the top-k L2 loss and Adam.

    Args:
        model: AutoEncoder kwargs (``input_size``, ``channels``, ``code_dim``).
        topk: pixels kept per image by the loss (already scaled to the input size).
        lr: Adam learning rate.
        image_every: log an image grid every this many steps (0 → never).
        channels_last: use the channels_last memory format (faster convolutions on CPU and GPU).
    """

    def __init__(self, model: dict, topk: int, lr: float = 2e-4, image_every: int = 500,
                 channels_last: bool = True) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.model = AutoEncoder(**model)
        self.topk, self.lr, self.image_every, self.channels_last = int(topk), float(lr), int(image_every), channels_last
        if channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.start_step: int | None = None

    def _fmt(self, x: Tensor) -> Tensor:
        return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x

    def forward(self, x: Tensor):
        return self.model(self._fmt(x))

    def on_train_start(self) -> None:
        self.start_step = int(self.global_step)

    def training_step(self, batch, batch_idx):
        inp, target = batch
        recon, _ = self(inp)
        loss = topk_l2_loss(recon, target, self.topk)
        self.log("train/loss", loss, prog_bar=True)
        if self.image_every and self.global_step % self.image_every == 0:
            self._log_grid(image_grid(inp, target, recon), "train")
        return loss

    def validation_step(self, batch, batch_idx):
        inp, target = batch
        recon, _ = self(inp)
        self.log("val/loss", topk_l2_loss(recon, target, self.topk), on_epoch=True, prog_bar=True)
        self.log("val/mse", torch.nn.functional.mse_loss(recon.float(), target.float()), on_epoch=True)
        if batch_idx == 0 and self.image_every:
            self._log_grid(image_grid(inp, target, recon), "val")

    def _log_grid(self, grid: np.ndarray, tag: str) -> None:
        if self.trainer is None or not self.trainer.is_global_zero:
            return
        for logger in self.loggers:
            experiment = getattr(logger, "experiment", None)
            if hasattr(experiment, "add_image"):  # TensorBoard
                experiment.add_image(f"{tag}/input_target_recon", grid, self.global_step, dataformats="HWC")
            elif logger.log_dir:
                import imageio.v3 as iio

                path = Path(logger.log_dir) / "images" / f"{tag}_step{self.global_step:07d}.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                iio.imwrite(path, grid)

    def configure_optimizers(self):
        return torch.optim.Adam(self.model.parameters(), lr=self.lr)
