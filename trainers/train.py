"""Hydra entry point: train the Augmented Auto-Encoder of one object, then save the encoder and its codebook.

    python -m trainers.train object=default preset=cpu [trainer=gpu|ddp] [logger=tensorboard] [key=value ...]

The run folder (``hydra.run.dir``, default ``outputs/train/<object>/<preset>``) holds the resolved config,
checkpoints (``checkpoints/last.ckpt``), logs with image grids and ``metrics.json``; a run restarted with the
same config resumes from ``last.ckpt``. The encoder (``encoder.pt``) and codebook (``codebook.pt``) land in
``paths.models`` (``outputs/models/<object>/<preset>``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import hydra
import lightning.pytorch as pl
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from datamodules.render_ae import RenderAEDataModule
from rbpf.autoencoder import save_autoencoder, topk_for_size
from rbpf.codebook import CanonicalView
from rbpf.objects import load_object
from trainers.autoencoder import AAEModule

__all__ = ["main", "train", "build_view", "resolve_topk", "build_datamodule", "build_module", "make_loggers"]


def build_view(cfg: DictConfig, obj) -> CanonicalView:
    return CanonicalView.for_object(obj, int(cfg.model.input_size), cfg.view.focal, float(cfg.view.fill))


def resolve_topk(cfg: DictConfig, obj) -> int:
    """``loss.topk`` when set, else the textured/textureless k at 128² scaled to the input size."""
    if cfg.loss.topk is not None:
        return int(cfg.loss.topk)
    k128 = cfg.loss.topk_textured if obj.textured else cfg.loss.topk_textureless
    return topk_for_size(int(k128), int(cfg.model.input_size))


def build_datamodule(cfg: DictConfig, obj, view: CanonicalView) -> RenderAEDataModule:
    d = cfg.data
    backgrounds = None if d.backgrounds is None else OmegaConf.to_container(d.backgrounds, resolve=True)
    return RenderAEDataModule(obj, view, OmegaConf.to_container(d.augment, resolve=True), backgrounds,
                              d.batch_size, d.num_workers, int(cfg.seed), d.val_batches, d.val_seed_offset,
                              d.mp_context)


def build_module(cfg: DictConfig, obj) -> AAEModule:
    m = cfg.model
    model = {"input_size": int(m.input_size), "channels": list(m.channels), "code_dim": int(m.code_dim)}
    return AAEModule(model, resolve_topk(cfg, obj), float(cfg.optim.lr), int(cfg.log.image_every),
                     bool(m.channels_last))


def make_loggers(cfg: DictConfig, run_dir: Path) -> list:
    kind = cfg.logger.kind
    if kind == "csv":
        return [pl.loggers.CSVLogger(run_dir, name="logs")]
    if kind == "tensorboard":
        try:
            return [pl.loggers.TensorBoardLogger(run_dir, name="logs"), pl.loggers.CSVLogger(run_dir, name="logs")]
        except ModuleNotFoundError as exc:
            raise ModuleNotFoundError(f"logger=tensorboard needs the tensorboard package ({exc}); "
                                      "pip install tensorboard, or use logger=csv") from None
    raise ValueError(f"logger.kind must be 'csv' or 'tensorboard', got {kind!r}")


def _val_loss(trainer: pl.Trainer, module, dm) -> float:
    return float(trainer.validate(module, datamodule=dm, verbose=False)[0]["val/loss"])


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train (or resume), save the encoder, build + evaluate the codebook. Returns the metrics dict (also
    written to ``<run_dir>/metrics.json``)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    pl.seed_everything(int(cfg.seed), workers=False, verbose=False)
    obj = load_object(OmegaConf.to_container(cfg.object, resolve=True))
    view = build_view(cfg, obj)
    module, dm = build_module(cfg, obj), build_datamodule(cfg, obj, view)

    tk = OmegaConf.to_container(cfg.trainer, resolve=True)
    ckpt_every = int(tk.pop("ckpt_every_n_steps"))
    ckpt_dir = run_dir / "checkpoints"
    checkpoint = pl.callbacks.ModelCheckpoint(dirpath=ckpt_dir, save_last=True, every_n_train_steps=ckpt_every,
                                              save_top_k=1, monitor=None)
    trainer = pl.Trainer(**tk, max_epochs=-1, check_val_every_n_epoch=None, default_root_dir=run_dir,
                         logger=make_loggers(cfg, run_dir), callbacks=[checkpoint])
    last = ckpt_dir / "last.ckpt"
    ckpt_path = str(last) if cfg.resume and last.is_file() else None
    metrics_path = run_dir / "metrics.json"
    previous = json.loads(metrics_path.read_text()) if ckpt_path and metrics_path.is_file() else {}

    initial = previous.get("heldout_loss_initial") if ckpt_path else _val_loss(trainer, module, dm)
    t = time.perf_counter()
    trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)
    fit_s = time.perf_counter() - t
    final = _val_loss(trainer, module, dm)
    metrics = {
        "object": obj.name, "preset": cfg.preset_name, "run_dir": str(run_dir), "resumed_from": ckpt_path,
        "start_step": module.start_step, "global_step": int(trainer.global_step), "fit_s": fit_s,
        "steps_per_s": (trainer.global_step - (module.start_step or 0)) / fit_s if fit_s > 0 else None,
        "precision": str(tk.get("precision")), "topk": module.topk, "view": asdict(view),
        "heldout_loss_initial": initial, "heldout_loss_final": final,
        "heldout_loss_ratio": final / initial if initial else None,
    }
    if trainer.is_global_zero:
        metrics.update(_export(cfg, obj, view, module, run_dir))
        metrics_path.write_text(json.dumps(metrics, indent=2))
        OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    return metrics


def _export(cfg: DictConfig, obj, view: CanonicalView, module: AAEModule, run_dir: Path) -> dict:
    """Save the encoder and (when configured) build + evaluate the codebook in ``paths.models``."""
    from trainers.codebook import build_and_save, evaluate_and_save

    models = Path(cfg.paths.models)
    encoder = module.model.float().to(memory_format=torch.contiguous_format).eval()
    extra = {"object": obj.name, "object_digest": obj.digest, "view": asdict(view), "preset": cfg.preset_name,
             "run_dir": str(run_dir), "global_step": int(module.global_step)}
    out = {"encoder": str(save_autoencoder(encoder, models / "encoder.pt", extra))}
    if cfg.codebook.build:
        book, pair_renderer = build_and_save(cfg, obj, view, encoder, rebuild=True)
        out["codebook"] = str(cfg.codebook.path)
        out["codebook_build"] = {k: book.meta[k] for k in ("render_s", "encode_s", "renders_per_s", "encodes_per_s")}
        if cfg.codebook.evaluate:
            out["lookup"] = evaluate_and_save(cfg, obj, view, encoder, book, pair_renderer)
    return out


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    metrics = train(cfg, HydraConfig.get().runtime.output_dir)
    summary = {k: metrics.get(k) for k in ("global_step", "heldout_loss_initial", "heldout_loss_final", "encoder",
                                            "codebook")}
    print(json.dumps(summary | {"lookup": {k: v.get("share_within") for k, v in metrics.get("lookup", {}).items()}},
                     indent=2))


if __name__ == "__main__":
    main()
