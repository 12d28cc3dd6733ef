"""Kills and signals: a training killed by SIGTERM or SIGKILL resumes on rerun to (about) the loss of an
uninterrupted run, SIGTERM exits non-zero, and a tracking rerun killed inside an old run folder reads as
incomplete, never as the old result."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trainers.compare import collect_runs

REPO = Path(__file__).resolve().parents[1]
TRAIN = ["preset=smoke", "codebook.build=false", "trainer.max_steps=30", "trainer.ckpt_every_n_steps=5",
         "trainer.val_check_interval=10"]


def _train_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "trainers.train", *TRAIN, f"paths.outputs={out}"]


def _kill_when(proc: subprocess.Popen, ready, sig, timeout: float = 120.0) -> tuple[int, str]:
    start = time.monotonic()
    while not ready() and proc.poll() is None and time.monotonic() - start < timeout:
        time.sleep(0.05)
    assert proc.poll() is None, "the job finished before it could be killed"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def _metrics(out: Path) -> dict:
    return json.loads((out / "train" / "default" / "smoke" / "metrics.json").read_text())


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("uninterrupted")
    subprocess.run(_train_cmd(out), cwd=REPO, check=True, capture_output=True, timeout=300)
    return _metrics(out)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_killed_training_resumes_to_the_loss_of_an_uninterrupted_run(tmp_path, uninterrupted, sig):
    run = tmp_path / "train" / "default" / "smoke"
    proc = subprocess.Popen(_train_cmd(tmp_path), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    code, err = _kill_when(proc, (run / "checkpoints" / "last.ckpt").is_file, getattr(signal, sig))
    manifest = json.loads((run / "run.json").read_text())
    if sig == "SIGTERM":  # a scheduler must not count it as done: 128 + 15, a checkpoint, a one-line reason
        assert code == 143
        last = err.strip().splitlines()[-1]
        assert last.startswith("train: Terminated: received SIGTERM at step ") and "rerun the same command" in last
        assert manifest["status"] == "failed" and "SIGTERM" in manifest["error"]
    else:
        assert code == -9 and manifest["status"] == "running"  # nothing ran after the kill: reads incomplete
    rerun = subprocess.run(_train_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    metrics = _metrics(tmp_path)
    assert metrics["resumed_from"].endswith("last.ckpt") and metrics["start_step"] >= 5
    assert metrics["global_step"] == uninterrupted["global_step"] == 30
    assert metrics["heldout_loss_initial"] == uninterrupted["heldout_loss_initial"]
    # measured (30 steps): uninterrupted 0.420, SIGTERM at step 6 → 0.416, SIGKILL at step 5 → 0.414 (the
    # resumed stream draws fresh samples, so not bit-identical); floor with a 10 % margin
    assert metrics["heldout_loss_final"] == pytest.approx(uninterrupted["heldout_loss_final"], rel=0.10)
    assert json.loads((run / "run.json").read_text())["status"] == "complete"


@pytest.mark.slow
def test_killed_tracking_rerun_into_an_old_folder_reads_as_incomplete(tmp_path, track_overrides):
    from omegaconf import OmegaConf

    from trainers.jobs import config_hash, write_manifest

    job = tmp_path / "sweep" / "0"  # an old, complete run of another config in the folder
    (job / ".hydra").mkdir(parents=True)
    old = OmegaConf.create({"filter": {"alpha": 0.1}})
    OmegaConf.save(old, job / ".hydra" / "config.yaml")
    (job / ".hydra" / "overrides.yaml").write_text("- filter.alpha=0.1\n")
    (job / "metrics.json").write_text(json.dumps({"add_auc": 99.0}))
    write_manifest(job, "complete", config_hash(old))
    assert [r.status for r in collect_runs(tmp_path / "sweep")] == ["ok"]
    cmd = [sys.executable, "-m", "trainers.track", *track_overrides, "filter.alpha=0.7", f"hydra.run.dir={job}"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    running = lambda: (job / "run.json").is_file() and '"running"' in (job / "run.json").read_text()
    _kill_when(proc, running, signal.SIGKILL)
    runs = collect_runs(tmp_path / "sweep")
    assert [r.status for r in runs] == ["incomplete"] and runs[0].metrics == {}
