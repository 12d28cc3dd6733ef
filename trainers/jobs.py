"""The failure policy every entry point shares (cf. lightning-hydra-template's ``task_wrapper``).

A job writes ``run.json`` (its manifest) twice: ``running`` with the hash of its config before any work, and
``complete`` (or ``failed`` with the one-line error) after its last artefact. A reader (``trainers.compare``)
trusts a run folder only when its manifest says ``complete`` for the config the folder holds, so a killed
rerun into an old folder reads as incomplete, never as the old result. Errors reach the user as one line with
their cause; in a multirun a failed job lets the sweep go on and :class:`FailedJobsExit` makes the sweep exit
non-zero at its end.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from rbpf.io import write_json

__all__ = ["build_object", "check_settings", "make_loggers", "log_to_loggers", "one_line", "config_hash", "MANIFEST", "write_manifest", "read_manifest", "run_task", "sweep_identity", "FailedJobsExit",
           "Terminated"]

log = logging.getLogger(__name__)

MANIFEST = "run.json"


def check_settings(checks, error: type[Exception] = ValueError) -> None:
    """Each ``(key, value, ok, expected)`` of ``checks`` passes ``ok(value)``, or ``error`` is raised in one line:
    ``"<key> must be <expected>, got <value>"`` (a value ``ok`` cannot even read, ``"abc"`` for a number, fails)."""
    for key, value, ok, expected in checks:
        try:
            good = bool(ok(value))
        except (TypeError, ValueError, OverflowError):
            good = False
        if not good:
            raise error(f"{key} must be {expected}, got {value!r}")


def one_line(exc: BaseException) -> str:
    """``Type: message`` of ``exc``, first line only. Hydra wraps every error raised while building a
    ``_target_`` in ``InstantiationException("Error in call to target '…':\n…")``, whose first line hides the
    cause: for those the cause is shown after the target."""
    from hydra.errors import InstantiationException

    prefix, root = "", exc
    while isinstance(root, InstantiationException) and root.__cause__ is not None:
        first = str(root).strip().splitlines()
        prefix += f"{first[0].rstrip(':')}: " if first else ""
        root = root.__cause__
    text = str(root).strip().splitlines()
    return prefix + f"{type(root).__name__}: {text[0] if text else ''}".rstrip(": ")


def config_hash(cfg: DictConfig) -> str:
    """sha1 of the job's config as Hydra saves it (``.hydra/config.yaml``, interpolations unresolved)."""
    return hashlib.sha1(OmegaConf.to_yaml(cfg).encode()).hexdigest()


def write_manifest(run_dir: str | Path, status: str, cfg_hash: str, **extra) -> Path:
    """Write ``run_dir/run.json`` = ``{"status", "config_hash", **extra}`` atomically."""
    return write_json(Path(run_dir) / MANIFEST, {"status": status, "config_hash": cfg_hash, "pid": os.getpid(),
                                                 **extra})


def read_manifest(run_dir: str | Path) -> dict | None:
    """The manifest of ``run_dir``, or None when absent or unreadable."""
    try:
        value = json.loads((Path(run_dir) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


class Terminated(Exception):
    """The job received SIGTERM (e.g. a scheduler's time limit)."""


def run_task(name: str, fn: Callable[[DictConfig, Path], dict], cfg: DictConfig, run_dir: str | Path,
             multirun: bool) -> tuple[int, dict | None]:
    """Run ``fn(cfg, run_dir)`` under the failure policy. Returns ``(exit code, result)``: 0 on success; on
    failure the manifest records the one-line error, which is logged and printed to stderr; a single run then
    returns 1 (143 for SIGTERM, 130 for Ctrl-C), a multirun job 0 so the sweep goes on (:class:`FailedJobsExit`
    ends it non-zero) — except Ctrl-C, which stops the sweep (``SystemExit`` 130). A multirun
    job's manifest also records its sweep (:func:`sweep_identity`)."""
    run_dir = Path(run_dir)
    digest = config_hash(cfg)
    sweep = sweep_identity() if multirun else {}
    write_manifest(run_dir, "running", digest, **sweep)
    try:
        result = fn(cfg, run_dir)
    except (Exception, KeyboardInterrupt) as exc:  # every failure of a job, reported in one line
        message = one_line(exc)
        write_manifest(run_dir, "failed", digest, error=message, **sweep)
        log.error("%s failed: %s (%s)", name, message, run_dir / MANIFEST)
        print(f"{name}: {message}", file=sys.stderr)  # the one-line error a user reads
        code = 143 if isinstance(exc, Terminated) else 130 if isinstance(exc, KeyboardInterrupt) else 1
        if multirun and not isinstance(exc, KeyboardInterrupt):
            return 0, None
        if multirun:  # Ctrl-C stops the whole sweep, not only this job (a SIGTERM, e.g. one SLURM job's limit, does not)
            raise SystemExit(code) from None
        return code, None
    write_manifest(run_dir, "complete", digest, **sweep)
    return 0, result


def sweep_identity() -> dict:
    """``{"sweep": {"dir", "started_ns"}}`` of the running multirun job: its sweep folder and when the sweep
    started (the ``multirun.yaml`` Hydra's sweeper writes first); ``{}`` when unknown. A later sweep into the
    same folder has a later start, so :mod:`trainers.compare` can leave out the jobs of earlier ones."""
    try:
        from hydra.core.hydra_config import HydraConfig

        folder = Path(HydraConfig.get().sweep.dir).resolve()
        return {"sweep": {"dir": str(folder), "started_ns": (folder / "multirun.yaml").stat().st_mtime_ns}}
    except Exception:  # no Hydra config (a direct call) or no multirun.yaml (another sweeper)
        return {}


class FailedJobsExit(Callback):
    """Hydra callback (``hydra.callbacks``): at the end of a multirun, exit non-zero when any job's manifest
    says it failed or never finished, naming how many."""

    def __init__(self) -> None:
        self.started = 0.0

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self.started = time.time() - 1.0  # manifests of earlier sweeps into the same folder do not count

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep = Path(config.hydra.sweep.dir)
        manifests = [read_manifest(p.parent) for p in sweep.rglob(MANIFEST) if p.stat().st_mtime >= self.started]
        bad = [m for m in manifests if m is None or m.get("status") != "complete"]
        if bad:
            print(f"multirun: {len(bad)} of {len(manifests)} jobs failed or did not finish (see their "
                  f"{MANIFEST} under {sweep})", file=sys.stderr)
            sys.exit(1)


#: The optional extra (pyproject) each logger needs.
_LOGGER_EXTRAS = {"TensorBoardLogger": "tensorboard", "WandbLogger": "wandb", "MLFlowLogger": "mlflow"}


def make_loggers(cfg: DictConfig, run_dir: str | Path) -> list:
    """The Lightning loggers of the ``logger`` group (one ``_target_`` per entry), writing under ``run_dir``.

    Raises:
        ModuleNotFoundError: in one line, naming the optional extra to install, when a logger's package is
            missing.
    """
    from hydra.utils import instantiate

    loggers = []
    for name, node in (cfg.get("logger") or {}).items():
        target = str(node.get("_target_", ""))
        kwargs = {"save_dir": str(run_dir)}
        if target.endswith("MLFlowLogger"):
            kwargs = {}  # MLflow stores runs under its tracking_uri
        try:
            loggers.append(instantiate(node, **kwargs))
        except Exception as err:  # Hydra wraps the ModuleNotFoundError of a missing package
            cause = err.__cause__ or err
            extra = _LOGGER_EXTRAS.get(target.rsplit(".", 1)[-1])
            if extra and isinstance(cause, (ModuleNotFoundError, ImportError)) or "not installed" in str(cause):
                raise ModuleNotFoundError(f"logger.{name} needs the optional extra: pip install 'rbpf[{extra}]' "
                                          f"(or choose logger=csv)") from None
            raise
    return loggers


#: Per-frame diagnostics logged as series (step = frame index).
_FRAME_SERIES = ("ess", "max_similarity", "entropy", "unique", "lost", "step_ms")


def log_to_loggers(loggers: list, cfg: DictConfig, metrics: dict, rows: list[dict]) -> None:
    """The run's config (as hyper-parameters), its per-frame diagnostics (``frame/<name>``, step = frame) and
    its scalar metrics (step = number of frames) to the Lightning loggers of the ``logger`` group, so tracking
    sweeps land in the experiment tracker training uses."""
    if not loggers:
        return
    params = {k: v for k, v in _flatten(OmegaConf.to_container(cfg, resolve=True)).items()
              if not k.startswith(("paths/", "hydra/"))}
    scalars = {k: float(v) for k, v in _flatten(metrics).items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and "coverage" not in k}
    for logger in loggers:
        logger.log_hyperparams(params)
        for row in rows:
            values = {f"frame/{k}": float(row[k]) for k in _FRAME_SERIES if row.get(k, "") != ""}
            if values:
                logger.log_metrics(values, step=int(row["frame"]))
        logger.log_metrics(scalars, step=len(rows))
        logger.finalize("success")


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        elif not isinstance(v, (list, tuple)):
            out[f"{prefix}{k}"] = v
    return out


def build_object(node):
    """The :class:`rbpf.objects.ObjectModel` of an ``object`` config: built from its ``_target_`` when it has
    one (e.g. ``object=bop``: :func:`datamodules.bop.bop_object`), else by :func:`rbpf.objects.load_object`."""
    from hydra.utils import instantiate

    from rbpf.objects import load_object

    if "_target_" in node:
        return instantiate(node)
    return load_object(OmegaConf.to_container(node, resolve=True))
