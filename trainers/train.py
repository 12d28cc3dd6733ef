"""Hydra entry point: train the Augmented Auto-Encoder of one object, then save the encoder and its codebook.

    python -m trainers.train object=default preset=cpu [trainer=gpu|ddp] [logger=tensorboard] [key=value ...]

The run folder (``hydra.run.dir``, default ``outputs/train/<object>/<preset>``) holds the resolved config,
checkpoints (``checkpoints/last.ckpt``), logs with image grids and ``metrics.json``; a run restarted with the
same config resumes from ``last.ckpt`` (a checkpoint of another configuration is parked, not resumed; with more
steps too, under a constant learning rate: :func:`train_key`). The encoder
(``encoder.pt``), codebook (``codebook.pt``) and ``metrics.json`` land in ``paths.models``
(``outputs/models/<object>/<preset>``).

Provenance-keyed reuse: ``encoder.pt`` carries a ``train_key`` (sha256 of the training-relevant resolved
config, see :func:`train_key`); with ``reuse=true`` a call whose key matches the saved encoder, and whose
codebook at ``codebook.path`` loads with its provenance key, trains nothing and returns the saved metrics.
A training with another key does not overwrite the folder's models: once it has finished, they move to
``paths.models/replaced/<their key>/``. In a multirun, each job trains into its own folder below
``paths.models``, named after the overrides the sweep varies (:func:`job_models_dir`), unless the sweep sets
``paths.models`` itself.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import math
import os
import re
import sys
import time
import shutil
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from rbpf.autoencoder import load_autoencoder, save_autoencoder, topk_for_size
from rbpf.codebook import CanonicalView, Codebook, codebook_key, codebook_spread, collapse_warning
from rbpf.io import load_torch, write_json
from rbpf.rotations import EulerGrid
from rbpf.precision import training_precision, usable_device
from trainers.jobs import Terminated, build_object, check_settings, make_loggers, run_task

if TYPE_CHECKING:
    import lightning.pytorch as pl

    from datamodules.render_ae import RenderAEDataModule
    from trainers.autoencoder import AAEModule

log = logging.getLogger(__name__)

__all__ = ["main", "train", "train_key", "reusable", "build_view", "resolve_topk", "build_datamodule",
           "build_module", "build_callbacks", "validate", "models_lock", "job_models_dir", "swept_keys", "archive_replaced",
           "resolve_threads", "training_threads"]

#: Trainer keys that change nothing about the trained weights (left out of the train key).
_NON_TRAINING_KEYS = ("enable_progress_bar", "log_every_n_steps", "ckpt_every_n_steps", "val_check_interval")
#: Data keys that change nothing about the training stream.
_NON_DATA_KEYS = ("mp_context", "val_batches", "val_seed_offset")
#: Options added after models were first trained, at the value that reproduces the training from before them:
#: left out of the key there, so those models are still reused.
_NEUTRAL = {("data", "augment", "reshift"): False, ("model", "antialias"): False, ("loss", "code_queue"): 0,
            ("loss", "code_wrong_scale"): None, ("loss", "code_hard_share"): 1.0, ("loss", "code_momentum"): None}


def train_key(cfg: DictConfig, obj, with_max_steps: bool = True) -> str:
    """sha256 of what determines the trained weights: object digest, model, data, trainer numbers (without
    progress/logging/checkpoint flags), optim, loss, view, seed and ``trainer.max_steps``.

    ``with_max_steps=False`` gives the key checkpoints are resumed under: it leaves ``trainer.max_steps`` out
    where the learning rate does not depend on it (``optim.schedule: constant``), so a run restarted with more
    steps continues its checkpoint. Under ``cosine`` every step's rate depends on it (step 2,400 of a 9,600-step
    schedule is not the end of a 2,400-step one), so it stays in and another length is another configuration."""
    c = lambda node: OmegaConf.to_container(node, resolve=True)
    trainer = {k: v for k, v in c(cfg.trainer).items() if k not in _NON_TRAINING_KEYS}
    if not with_max_steps and cfg.optim.schedule == "constant":
        trainer.pop("max_steps")
    data = {k: v for k, v in c(cfg.data).items() if k not in _NON_DATA_KEYS}
    if isinstance(data.get("backgrounds"), dict):
        data["backgrounds"].pop("cache", None)  # where the photos are archived, not which
        if data["backgrounds"].get("folder"):  # which photos: the folder's files, not only its path
            from datamodules.backgrounds import PhotoArchive

            stats = PhotoArchive.key(data["backgrounds"]["folder"], data["backgrounds"].get("limit"))[2]
            # names and sizes, not times: a copy of the same photos keeps the key
            data["backgrounds"]["folder_files"] = hashlib.sha256(
                json.dumps([(name, size) for name, size, _ in stats]).encode()).hexdigest()
    blob = {"object": obj.digest, "model": c(cfg.model), "data": data, "trainer": trainer, "optim": c(cfg.optim),
            "loss": c(cfg.loss), "view": c(cfg.view), "seed": int(cfg.seed)}
    for (*parents, leaf), neutral in _NEUTRAL.items():
        node = blob
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf in node and node[leaf] == neutral:
            del node[leaf]
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


#: Overrides that choose the object or where results go, not the weights: left out of a sweep job's folder
#: (an override of another ``object.<field>``, e.g. ``object.recentre``, changes the weights and stays in).
_PLACE_KEYS = ("object", "object.obj_id", "object.name")
_PLACE_GROUPS = ("preset", "preset_name", "paths", "hydra", "reuse", "resume", "ckpt_path", "threads", "logger",
                 "callbacks")
#: The files of a trained model in ``paths.models``.
_MODEL_FILES = ("encoder.pt", "codebook.pt", "metrics.json", "lookup.json")


def _override_key(o: str) -> str:
    return o.lstrip("+~").split("=", 1)[0]


def _swept_name(key: str) -> str:
    """An override's key as :func:`swept_keys` names it: a config group without its ``@package``
    (``model@m.x`` → ``model``, as Hydra's ``key_or_group``)."""
    return key.split("@", 1)[0]


def job_models_dir(models: str | Path, overrides: Sequence[str], swept: set[str] | None = None) -> Path:
    """The models folder of one job of a training sweep: ``models`` / the job's overrides that can change the
    weights, sorted and comma-joined (e.g. ``optim.lr=0.001,trainer.max_steps=4800``); ``models`` itself when
    the job overrides only the object, preset, output places or logging (a sweep over objects keeps each
    object's usual folder). With ``swept`` (the keys the sweep varies, :func:`swept_keys`), an override the
    whole sweep shares (``trainer=gpu``, ``data.backgrounds.folder=…``) names no folder either: every job has it,
    so it tells no two jobs apart. A name over 120 characters is shortened to its start and a digest.

    Shape: overrides as Hydra lists them (``key=value``, ``+key=value``, ``group/option=value``)
    """
    def placed(o: str) -> bool:
        key = _override_key(o)
        return key in _PLACE_KEYS or key.split(".", 1)[0].split("/", 1)[0] in _PLACE_GROUPS \
            or (swept is not None and _swept_name(key) not in swept)

    kept = sorted(o.lstrip("+~") for o in overrides if not placed(o))
    if not kept:
        return Path(models)
    name = re.sub(r"[^A-Za-z0-9._=,+\-\[\]]", "_", ",".join(kept))  # no '/', quotes, spaces or '${'
    if len(name) > 120:
        name = name[:100] + "-" + hashlib.sha256(name.encode()).hexdigest()[:12]
    return Path(models) / name


def swept_keys(sweep_dir: str | Path) -> set[str] | None:
    """The keys a multirun varies (more than one value: ``a=1,2``, ``range(…)``, ``choice(…)``, or a
    ``hydra.sweeper.params`` entry), read from the ``multirun.yaml`` Hydra's sweeper saves in ``sweep_dir``
    before it launches the jobs; None when there is none (another sweeper): then every override counts."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    path = Path(sweep_dir) / "multirun.yaml"
    try:
        saved = OmegaConf.load(path)
        task = [str(o) for o in saved.hydra.overrides.task]
        params = saved.hydra.sweeper.get("params") or {}
        task += [f"{k}={v}" for k, v in params.items()]
        parsed = OverridesParser.create().parse_overrides(task)
    except Exception:  # missing, unreadable or unparsable: fall back to every override
        return None
    return {o.key_or_group for o in parsed if o.is_sweep_override()}


def archive_replaced(models: Path, key: str) -> Path | None:
    """Move the model files of ``models`` (:data:`_MODEL_FILES`) out of the way into
    ``models/replaced/<first 12 characters of their train key>/`` when the encoder there was trained with
    another key than ``key``; returns that folder (None when there is nothing to move)."""
    path = models / "encoder.pt"
    if not path.is_file():
        return None
    try:
        old = str(load_autoencoder(path).extra.get("train_key") or "unkeyed")
    except Exception:  # unreadable (any way a file can be broken): kept all the same, under that name
        old = "unreadable"
    if old == key:
        return None
    dest, n = models / "replaced" / old[:12], 1
    while dest.exists():
        n += 1
        dest = models / "replaced" / f"{old[:12]}-{n}"
    dest.mkdir(parents=True)
    for name in _MODEL_FILES:
        if (models / name).is_file():
            shutil.move(models / name, dest / name)
    log.warning("%s held models of another training config (train key %s…): moved to %s", models, old[:12], dest)
    return dest


def build_view(cfg: DictConfig, obj) -> CanonicalView:
    return CanonicalView.for_object(obj, int(cfg.model.input_size), cfg.view.focal, float(cfg.view.fill))


def resolve_topk(cfg: DictConfig, obj) -> int:
    """``loss.topk`` when set, else the textured/textureless k at 128² scaled to the input size."""
    if cfg.loss.topk is not None:
        return int(cfg.loss.topk)
    k128 = cfg.loss.topk_textured if obj.textured else cfg.loss.topk_textureless
    return topk_for_size(int(k128), int(cfg.model.input_size))


def build_datamodule(cfg: DictConfig, obj, view: CanonicalView) -> RenderAEDataModule:
    """The training data: the keys of ``cfg.data`` are :class:`RenderAEDataModule`'s parameters, by name."""
    from datamodules.render_ae import RenderAEDataModule

    return RenderAEDataModule(obj, view, seed=int(cfg.seed), **OmegaConf.to_container(cfg.data, resolve=True))


def _option(cfg: DictConfig, *path: str):
    """``cfg``'s value at ``path``, or for a config saved before that option existed its :data:`_NEUTRAL`
    value (the one source of those values: the training from before the option)."""
    node = cfg
    for key in path[:-1]:
        node = node[key]
    return node.get(path[-1], _NEUTRAL[path])


def build_module(cfg: DictConfig, obj) -> AAEModule:
    from trainers.autoencoder import AAEModule

    m, o = cfg.model, cfg.optim
    model = {"input_size": int(m.input_size), "channels": list(m.channels), "code_dim": int(m.code_dim),
             "norm": m.norm, "antialias": bool(_option(cfg, "model", "antialias"))}
    loss = cfg.loss
    wrong_scale = _option(cfg, "loss", "code_wrong_scale")
    return AAEModule(
        model, topk=resolve_topk(cfg, obj), lr=float(o.lr), image_every=int(cfg.log.image_every),
        channels_last=bool(m.channels_last), schedule=o.schedule, warmup_steps=int(o.warmup_steps),
        total_steps=int(cfg.trainer.max_steps), min_lr_ratio=float(o.min_lr_ratio),
        resume_key=train_key(cfg, obj, with_max_steps=False), code_weight=float(loss.code_weight),
        code_temperature=float(loss.code_temperature),
        # a plain list: a ListConfig in the hyper-parameters breaks weights-only loads
        code_zoom=None if loss.code_zoom is None else [float(v) for v in loss.code_zoom],
        code_zoom_input=bool(loss.code_zoom_input), code_queue=int(_option(cfg, "loss", "code_queue")),
        code_wrong_scale=None if wrong_scale is None else [float(v) for v in wrong_scale],
        code_hard_share=float(_option(cfg, "loss", "code_hard_share")),
        code_momentum=None if (momentum := _option(cfg, "loss", "code_momentum")) is None else float(momentum))


@contextmanager
def models_lock(models: Path) -> Iterator[None]:
    """Hold an exclusive lock on the models folder while training into it: a second training into the same
    ``paths.models`` fails at once with a one-line error instead of mixing its encoder with the other's
    codebook. The lock (``flock`` on ``.train.lock``) dies with its process, so a killed run leaves none."""
    models.mkdir(parents=True, exist_ok=True)
    path = models / ".train.lock"
    with path.open("a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RuntimeError(f"{models} is being trained into by {holder}; wait for it or set another "
                               "paths.models") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _val_loss(trainer: pl.Trainer, module, dm) -> float:
    return float(trainer.validate(module, datamodule=dm, verbose=False)[0]["val/loss"])


def final_val_loss(trainer: pl.Trainer, module: AAEModule, dm) -> float:
    """The held-out loss of the trained weights: the fit's own validation when it ran at the last step (every
    preset's ``val_check_interval`` divides its ``max_steps``; the same fixed batches and weights, so the same
    number: 0.8212934136390686 both ways on the fixture's recipe), else a validation now. Saves one validation
    per training: its render of the held-out batches and its DataLoader worker's start (20-27 s for the
    fixture's recipe on a 2-core AVX2 host). Stochastic weight averaging swaps the weights at the fit's end
    without a step: with that callback the final weights are always validated anew."""
    from lightning.pytorch.callbacks import StochasticWeightAveraging

    last = trainer.callback_metrics.get("val/loss")
    swapped = any(isinstance(cb, StochasticWeightAveraging) for cb in trainer.callbacks)
    if last is not None and module.validated_step == int(trainer.global_step) and not swapped:
        return float(last)
    return _val_loss(trainer, module, dm)


def reusable(cfg: DictConfig, obj, view: CanonicalView, key: str) -> dict | None:
    """The saved metrics (with ``reused: True``) when ``paths.models/encoder.pt`` has train key ``key``, else
    None. With ``codebook.build``, ``codebook`` is the codebook at ``codebook.path`` when it loads with its
    provenance key; when it is missing, unreadable or of another key, ``codebook_problem`` says why instead
    (the encoder is still good: :func:`train` rebuilds only the codebook)."""
    models = Path(cfg.paths.models)
    path = models / "encoder.pt"
    if not path.is_file():
        return None
    try:
        encoder = load_autoencoder(path)
    except ValueError as err:  # CorruptFileError included: retrain over it
        log.warning("%s; training a new one", err)
        return None
    if encoder.extra.get("train_key") != key:
        return None
    out = {"encoder": str(path)}
    if cfg.codebook.build:
        book_key = codebook_key(obj, view, EulerGrid(float(cfg.codebook.grid_step_deg)), encoder)
        try:
            Codebook.load(cfg.codebook.path, expected_key=book_key)
            out["codebook"] = str(cfg.codebook.path)
        except (FileNotFoundError, ValueError) as err:  # missing, another key (CodebookMismatchError), or unreadable
            out["codebook_problem"] = str(err).splitlines()[0] if str(err) else type(err).__name__
    saved = models / "metrics.json"
    metrics = json.loads(saved.read_text()) if saved.is_file() else {}
    if metrics.get("train_key") != key:
        metrics = {"object": obj.name, "preset": cfg.preset_name, "train_key": key}
    return metrics | out | {"reused": True}


def build_callbacks(cfg: DictConfig, ckpt_dir: Path) -> list:
    """The Lightning callbacks of ``callbacks`` (one ``_target_`` each); checkpoints go to ``ckpt_dir``."""
    from hydra.utils import instantiate

    out = []
    for node in (cfg.get("callbacks") or {}).values():
        extra = {"dirpath": str(ckpt_dir)} if str(node.get("_target_", "")).endswith("ModelCheckpoint") else {}
        out.append(instantiate(node, **extra))
    return out


def _checkpoints(ckpt_dir: Path) -> list[Path]:
    """``last.ckpt`` first, then the step checkpoints, newest first."""
    return [p for p in [ckpt_dir / "last.ckpt"] + sorted((p for p in ckpt_dir.glob("*.ckpt") if p.name != "last.ckpt"),
                                                           key=lambda p: p.stat().st_mtime, reverse=True) if p.is_file()]


def _checkpoint_step(path: Path, module: AAEModule) -> int:
    """The global step of the explicit ``ckpt_path`` checkpoint, once it is known to be a training checkpoint
    whose weights fit ``module`` (one-line ValueErrors otherwise: an exported ``encoder.pt``, another network)."""
    blob = load_torch(path, "ckpt_path checkpoint", mmap=True)  # the shapes only
    if not isinstance(blob, dict) or not isinstance(blob.get("state_dict"), dict):
        raise ValueError(f"ckpt_path: {path} is not a training checkpoint (no state_dict); expected a run's "
                         "checkpoints/last.ckpt or a step checkpoint, not an exported encoder.pt")
    mine = module.state_dict()
    shared = [k for k in blob["state_dict"] if k in mine]
    wrong = [k for k in shared if tuple(blob["state_dict"][k].shape) != tuple(mine[k].shape)]
    if not shared or wrong:
        what = f"{wrong[0]} is {tuple(blob['state_dict'][wrong[0]].shape)}, this model's " \
               f"{tuple(mine[wrong[0]].shape)}" if wrong else "none of its weights are this model's"
        raise ValueError(f"ckpt_path: {path} holds another network ({what}); pass the model settings (preset, "
                         "model.*) it was trained with")
    return int(blob.get("global_step", 0))


def _resume_checkpoint(ckpt_dir: Path, resume_key: str, max_steps: int | None = None) -> tuple[Path, int] | None:
    """The newest readable checkpoint of this configuration in ``ckpt_dir`` (``last.ckpt`` first, then the
    step checkpoints) at a step within ``max_steps``, and its global step, or None. An unreadable one (a kill while
    it was written) is skipped with a warning. A checkpoint of another configuration — job N of an earlier sweep,
    whose run folder job N of this sweep reuses — is not overwritten: it is parked in ``ckpt_dir/other/<its key>/``
    (with a warning), and this configuration's parked checkpoints move back first, so re-running either sweep
    resumes where it stopped. So is one of this configuration past ``max_steps`` (a longer run's, under a constant
    learning rate): Lightning would stop at once and this run would export its later weights as its own; it stays
    parked until a run long enough comes, which then continues the further of the two."""
    def key_of(path: Path) -> tuple[str | None, int] | None:
        try:
            # two scalars of the file: its tensors mapped, not read (a `paper` checkpoint is 239 MB)
            blob = load_torch(path, "training checkpoint", mmap=True)
        except Exception as err:  # truncated / corrupt: fall back to the previous checkpoint
            log.warning("%s is unreadable (%s); trying the previous checkpoint", path, type(err).__name__)
            return None
        return blob.get("resume_key"), int(blob.get("global_step", 0))

    within = lambda step: max_steps is None or step <= max_steps
    found = {path: key_of(path) for path in _checkpoints(ckpt_dir)}
    for path, info in found.items():
        if info is not None and (info[0] != resume_key or not within(info[1])):
            parked = ckpt_dir / "other" / str(info[0] or "unkeyed")[:16]
            parked.mkdir(parents=True, exist_ok=True)
            os.replace(path, parked / path.name)
            why = "belongs to another configuration" if info[0] != resume_key else \
                f"is at step {info[1]}, past trainer.max_steps={max_steps}"
            log.warning("%s %s; kept in %s, not resumed from", path, why, parked)
    mine = ckpt_dir / "other" / resume_key[:16]
    if mine.is_dir():
        for path in mine.glob("*.ckpt"):
            info, here = key_of(path), ckpt_dir / path.name
            if info is None or not within(info[1]):
                continue
            present = found.get(here) if here.exists() else None
            if here.exists() and not (present and present[0] == resume_key and present[1] < info[1]):
                continue  # the name is taken by a checkpoint as far or further (or unreadable): it stays
            if here.exists():  # the further one comes back, the other takes its place
                os.replace(here, path.with_suffix(".swap"))
            os.replace(path, here)
            if path.with_suffix(".swap").exists():
                os.replace(path.with_suffix(".swap"), path)
            found[here] = (resume_key, info[1])
        if not any(mine.glob("*.ckpt")):
            shutil.rmtree(mine, ignore_errors=True)
    for path in _checkpoints(ckpt_dir):
        info = found.get(path)
        if info is not None and info[0] == resume_key and within(info[1]):
            return path, info[1]
    return None


def validate(cfg: DictConfig) -> None:
    """Check the settings read after training (codebook grid, evaluation sizes) before any work starts, so a
    bad value fails in a second, not after hours of training."""
    finite = lambda lo: (lambda v: lo <= float(v) < math.inf)
    check_settings((
            ("codebook.grid_step_deg", cfg.codebook.grid_step_deg, lambda v: 0 < float(v) < math.inf,
             "a number of degrees > 0 that divides 360 and 180"),
            ("seed", cfg.seed, lambda v: str(int(v)) == str(v).strip(), "an integer"),
            ("model.code_dim", cfg.model.code_dim, lambda v: int(v) >= 1, ">= 1"),
            ("trainer.val_check_interval", cfg.trainer.get("val_check_interval", 1), lambda v: int(v) >= 1,
             ">= 1 (steps between validations)"),
            ("data.pool_size", cfg.data.get("pool_size"), lambda v: v is None or int(v) >= 1, "null or >= 1"),
            ("data.pool_refresh", cfg.data.get("pool_refresh"), lambda v: v is None or int(v) >= 0, "null or >= 0"),
            ("data.augment.shift_px", cfg.data.augment.get("shift_px", 0), finite(0), "a finite number of pixels >= 0"),
            ("loss.code_weight", cfg.loss.get("code_weight", 0.0), finite(0), "a finite number >= 0"),
            ("loss.code_temperature", cfg.loss.get("code_temperature", 0.1), lambda v: 0 < float(v) < math.inf,
             "a finite number > 0")))
    EulerGrid(float(cfg.codebook.grid_step_deg))  # raises for a step that does not divide 360° and 180°
    check_settings((
            ("codebook.eval_n", cfg.codebook.get("eval_n", 1), lambda v: int(v) >= 1, ">= 1"),
            ("trainer.max_steps", cfg.trainer.max_steps, lambda v: int(v) >= 1, ">= 1"),
            ("data.batch_size", cfg.data.batch_size, lambda v: int(v) >= 1, ">= 1"),
            ("data.num_workers", cfg.data.num_workers, lambda v: int(v) >= 0, ">= 0"),
            ("data.val_batches", cfg.data.val_batches, lambda v: int(v) >= 1, ">= 1 (the held-out loss)"),
            ("optim.lr", cfg.optim.lr, lambda v: 0 < float(v) < math.inf, "a finite number > 0"),
            ("optim.warmup_steps", cfg.optim.get("warmup_steps", 0), lambda v: int(v) >= 0, ">= 0"),
            ("codebook.batch_size", cfg.codebook.batch_size, lambda v: int(v) >= 1, ">= 1 (views rendered at once)"),
            ("view.fill", cfg.view.fill, lambda v: 0 < float(v) <= 1, "in (0, 1] (the object's share of the crop)")))
    usable_device(cfg.codebook.device, "codebook.device")


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train (or resume, or with ``reuse`` skip when the saved encoder's train key matches: a missing, unreadable
    or stale codebook beside it is then built anew), save the encoder, build + evaluate the codebook. Returns the metrics dict (also written to ``<run_dir>/metrics.json`` and
    ``paths.models/metrics.json``); ``reused`` tells whether training was skipped."""
    run_dir = Path(run_dir)
    validate(cfg)
    # bf16 on a CPU that emulates it is 27x slower per step: 32-true there (the key says which was used)
    if cfg.trainer.get("precision") is not None:
        cfg.trainer.precision = training_precision(cfg.trainer.precision, cfg.trainer.get("accelerator", "auto"))
    obj = build_object(cfg.object)
    view = build_view(cfg, obj)
    key = train_key(cfg, obj)
    if cfg.reuse:
        reused = reusable(cfg, obj, view, key)
        if reused is not None and "codebook_problem" in reused:
            with _training_threads(cfg):  # as the codebook a fit ends with is built
                return _rebuild_codebook(cfg, obj, view, reused)
        if reused is not None:
            log.info(f"reused {reused['encoder']} and {reused.get('codebook', '(no codebook)')}: "
                  f"train key {key[:12]}… matches; pass reuse=false to retrain")
            return _with_current_lookup(cfg, obj, view, reused)
    with _training_threads(cfg), models_lock(Path(cfg.paths.models)):
        return _fit_and_export(cfg, obj, view, key, run_dir)


@contextmanager
def _training_threads(cfg: DictConfig) -> Iterator[None]:
    """torch's intra-op threads at :func:`resolve_threads` of ``cfg`` inside, the caller's again after (e.g. the
    demo's tracking keeps its own)."""
    threads = torch.get_num_threads()
    wanted = resolve_threads(cfg)
    if wanted is not None:
        torch.set_num_threads(wanted)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def resolve_threads(cfg: DictConfig) -> int | None:
    """The intra-op threads a training-side entry point (``train``, ``trainers.codebook``) should use for ``cfg``:
    :func:`training_threads` of ``cfg.threads`` with ``cfg.trainer``'s precision resolved for this machine
    (:func:`rbpf.precision.training_precision`) and its accelerator. None: leave torch's."""
    precision = cfg.trainer.get("precision")
    accelerator = cfg.trainer.get("accelerator", "auto")
    if precision is not None:
        precision = training_precision(precision, accelerator)
    return training_threads(cfg.threads, precision, accelerator)


def training_threads(threads, precision=None, accelerator: str = "auto") -> int | None:
    """torch's intra-op threads for training, None to leave torch's (by default every core): ``threads`` as
    given, or for ``'auto'`` one thread when a CPU trains in bfloat16 — its steps are fast enough that the
    render worker needs the other core (measured on 2 AMX cores: 2 threads + the worker thrash) — and torch's
    otherwise, when compute dominates (a CPU in float32: 0.67 → 0.97 steps/s with 2 threads instead of 1 on
    the 2-core AVX2 machine; a GPU). ``precision`` is the resolved one
    (:func:`rbpf.precision.training_precision`).

    Raises:
        ValueError: ``threads`` is neither a positive integer, None nor ``'auto'``.
    """
    if threads is None:
        return None
    if str(threads) == "auto":
        on_cpu = str(accelerator) == "cpu" or (str(accelerator) == "auto" and not torch.cuda.is_available())
        return 1 if on_cpu and str(precision).startswith("bf16") else None
    try:
        n = int(threads)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise ValueError(f"threads must be a positive integer, null or 'auto', got {threads!r}")
    return n


def _with_current_lookup(cfg: DictConfig, obj, view: CanonicalView, reused: dict) -> dict:
    """``reused`` with its lookup measured again when the codebook's was counted under another symmetry of the
    object (a new ``object.symmetry`` changes neither key, so the models are reused but their lookup is stale)."""
    if not (cfg.codebook.build and cfg.codebook.evaluate and "codebook" in reused):
        return reused
    from trainers.codebook import evaluate_and_save, lookup_is_current, pair_renderer

    book = Codebook.load(reused["codebook"])
    if lookup_is_current(book, obj):
        return reused
    log.info("lookup of %s was measured under another symmetry of %s (or before symmetries were recorded): "
             "measuring it again", reused["codebook"], obj.name)
    pr, _ = pair_renderer(cfg, obj, view)
    try:
        with models_lock(Path(cfg.paths.models)):
            lookup = evaluate_and_save(cfg, obj, view, load_autoencoder(reused["encoder"]), book, pr)
    finally:
        pr.renderer.close()
    reused = reused | {"lookup": lookup, "spread": lookup["spread"]}
    write_json(Path(cfg.paths.models) / "metrics.json", {k: v for k, v in reused.items() if k != "reused"})
    return reused


def _rebuild_codebook(cfg: DictConfig, obj, view: CanonicalView, reused: dict) -> dict:
    """``reused`` (an encoder whose train key matches) with its codebook built and evaluated anew, because the
    one at ``codebook.path`` is missing, unreadable or of another key (``reused["codebook_problem"]``): the
    encoder's training is not lost to a bad codebook file."""
    problem = reused.pop("codebook_problem")
    for stale in ("lookup", "spread", "codebook_build", "codebook_build_s"):  # the old codebook's
        reused.pop(stale, None)
    log.warning("reused %s (its train key matches), but %s: building its codebook anew", reused["encoder"], problem)
    encoder = load_autoencoder(reused["encoder"])
    with models_lock(Path(cfg.paths.models)):
        reused = reused | _codebook_of(cfg, obj, view, encoder) | {"codebook_rebuilt": problem}
    write_json(Path(cfg.paths.models) / "metrics.json", {k: v for k, v in reused.items() if k != "reused"})
    return reused


def _fit_and_export(cfg: DictConfig, obj, view: CanonicalView, key: str, run_dir: Path) -> dict:
    import lightning.pytorch as pl
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from trainers.autoencoder import CheckpointOnSigterm

    run_dir.mkdir(parents=True, exist_ok=True)
    pl.seed_everything(int(cfg.seed), workers=False, verbose=False)
    module, dm = build_module(cfg, obj), build_datamodule(cfg, obj, view)

    tk = OmegaConf.to_container(cfg.trainer, resolve=True)
    tk.pop("ckpt_every_n_steps")  # read by callbacks.model_checkpoint
    ckpt_dir = run_dir / "checkpoints"
    last = ckpt_dir / "last.ckpt"
    trainer = pl.Trainer(**tk, max_epochs=-1, check_val_every_n_epoch=None, default_root_dir=run_dir,
                         logger=make_loggers(cfg, run_dir),
                         callbacks=build_callbacks(cfg, ckpt_dir) + [CheckpointOnSigterm(last)])
    if cfg.get("ckpt_path"):
        resume = (Path(cfg.ckpt_path), _checkpoint_step(Path(cfg.ckpt_path), module))
        if resume[1] > int(cfg.trainer.max_steps):  # fit would stop at once and export its weights as this run's
            raise ValueError(f"ckpt_path: {resume[0]} is at step {resume[1]}, past trainer.max_steps="
                             f"{cfg.trainer.max_steps}; its weights are not a {cfg.trainer.max_steps}-step encoder "
                             f"(set trainer.max_steps >= {resume[1]} to continue it)")
    else:
        # parks another configuration's checkpoints, and this one's past max_steps
        resume = _resume_checkpoint(ckpt_dir, module.resume_key, int(cfg.trainer.max_steps))
        resume = resume if cfg.resume else None
    ckpt_path = str(resume[0]) if resume is not None else None
    dm.resume_step = resume[1] if resume is not None else 0
    metrics_path = run_dir / "metrics.json"
    if ckpt_path is None:
        module.heldout_loss_initial = _val_loss(trainer, module, dm)
    t = time.perf_counter()
    try:
        # our own checkpoints (their resume key checked); older ones hold OmegaConf containers in their
        # hyper-parameters, which torch's weights-only loading refuses
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path, weights_only=False)
    except SIGTERMException as exc:  # a SystemExit(None); CheckpointOnSigterm saved last.ckpt
        raise Terminated(f"received SIGTERM at step {trainer.global_step}; saved {last}; rerun the same command "
                         "to resume") from exc
    fit_s = time.perf_counter() - t
    final = final_val_loss(trainer, module, dm)
    _check_finite(module, final, int(trainer.global_step))
    initial = module.heldout_loss_initial  # restored from the checkpoint on resume
    metrics = {
        "object": obj.name, "preset": cfg.preset_name, "run_dir": str(run_dir), "resumed_from": ckpt_path,
        "start_step": module.start_step, "global_step": int(trainer.global_step), "fit_s": fit_s,
        "steps_per_s": (trainer.global_step - (module.start_step or 0)) / fit_s if fit_s > 0 else None,
        "samples_per_s": (trainer.global_step - (module.start_step or 0)) * dm.batch_size / fit_s if fit_s > 0 else None,
        "precision": str(tk.get("precision")), "topk": module.topk, "view": asdict(view),
        "heldout_loss_initial": initial, "heldout_loss_final": final,
        "heldout_loss_ratio": final / initial if initial else None, "train_key": key, "reused": False,
    }
    if trainer.is_global_zero:
        metrics.update(_export(cfg, obj, view, module, run_dir, key))
        write_json(metrics_path, metrics)
        write_json(Path(cfg.paths.models) / "metrics.json", metrics)
        OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    return metrics


def _check_finite(module: AAEModule, heldout_loss: float, step: int) -> None:
    """Refuse to export a diverged training: every weight and BatchNorm statistic of the network, and the final
    held-out loss, must be finite (NaN weights would become an encoder and a codebook of NaN codes, and the
    tracker would fail far from the cause).

    Raises:
        FloatingPointError: in one line, naming the step and what is not finite; nothing is exported.
    """
    bad = [name for name, v in module.model.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad or not math.isfinite(heldout_loss):
        what = f"{len(bad)} weight tensors ({bad[0]}, …) are not finite" if bad else f"the held-out loss is {heldout_loss}"
        raise FloatingPointError(f"training diverged by step {step}: {what}; nothing exported (lower optim.lr, "
                                 "check the loss weights; the run's checkpoints hold the diverged weights)")


def _export(cfg: DictConfig, obj, view: CanonicalView, module: AAEModule, run_dir: Path, key: str) -> dict:
    """Save the encoder and (when configured) build + evaluate the codebook in ``paths.models``."""
    models = Path(cfg.paths.models)
    archive_replaced(models, key)
    encoder = module.model.float().to(memory_format=torch.contiguous_format).eval()
    extra = {"object": obj.name, "object_digest": obj.digest, "view": asdict(view), "preset": cfg.preset_name,
             "run_dir": str(run_dir), "global_step": int(module.global_step), "train_key": key}
    out = {"encoder": str(save_autoencoder(encoder, models / "encoder.pt", extra))}
    if cfg.codebook.build:
        out |= _codebook_of(cfg, obj, view, encoder)
    return out


def _codebook_of(cfg: DictConfig, obj, view: CanonicalView, encoder) -> dict:
    """Build the codebook of ``encoder`` at ``codebook.path`` (replacing what is there) and, with
    ``codebook.evaluate``, evaluate it (lookup, spread, failure threshold); else only its spread. Returns the
    metrics' ``codebook``, ``codebook_build_s``, ``codebook_build``, ``spread`` and ``lookup`` entries."""
    from trainers.codebook import build_and_save, evaluate_and_save

    t = time.perf_counter()
    book, pair_renderer = build_and_save(cfg, obj, view, encoder, rebuild=True)
    out = {"codebook": str(cfg.codebook.path), "codebook_build_s": time.perf_counter() - t,
           "codebook_build": {k: book.meta[k] for k in ("render_s", "encode_s", "renders_per_s", "encodes_per_s")}}
    try:
        if cfg.codebook.evaluate:
            out["lookup"] = evaluate_and_save(cfg, obj, view, encoder, book, pair_renderer)
            out["spread"] = out["lookup"]["spread"]
        else:
            out["spread"] = codebook_spread(book.codes)
            warning = collapse_warning(out["spread"], obj.name)
            if warning:
                log.warning(warning)
            book.meta.update(spread=out["spread"], collapsed=warning is not None)
            book.save(cfg.codebook.path)
    finally:
        pair_renderer.renderer.close()
    return out


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    overrides = list(hc.overrides.task)

    def job(cfg: DictConfig, run_dir: Path) -> dict:
        # after run_task fingerprinted the config as Hydra saved it: a sweep job's own models folder
        if multirun and not any(o.lstrip("+~").startswith("paths.models=") for o in overrides):
            folder = job_models_dir(cfg.paths.models, overrides, swept_keys(hc.sweep.dir))
            if folder != Path(cfg.paths.models):
                cfg.paths.models = str(folder)
        return train(cfg, run_dir)

    code, metrics = run_task("train", job, cfg, hc.runtime.output_dir, multirun)
    if metrics is None:
        if code:
            sys.exit(code)
        return
    summary = {k: metrics.get(k) for k in ("reused", "global_step", "heldout_loss_initial", "heldout_loss_final",
                                            "encoder", "codebook")}
    lookup = {k: v.get("share_within") for k, v in metrics.get("lookup", {}).items()
              if isinstance(v, dict) and "share_within" in v}
    extra = {"lookup": lookup, "lost_threshold": metrics.get("lookup", {}).get("lost_threshold", {}).get("lost_threshold"),
             "spread_p01": metrics.get("spread", {}).get("cosine_p01")}
    log.info("summary\n%s", json.dumps(summary | extra, indent=2))


if __name__ == "__main__":
    main()
