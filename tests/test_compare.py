import json
from pathlib import Path

import pytest

from trainers.compare import collect_runs, main, markdown_table, plot_metric, summary_table


def _job(root: Path, i: int, overrides: list[str], metrics=None, failed: str | None = None) -> Path:
    """A job folder as trainers.jobs.run_task leaves it: config, overrides, metrics, and its manifest."""
    from omegaconf import OmegaConf

    from trainers.jobs import config_hash, write_manifest

    job = root / str(i)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    cfg = OmegaConf.create({"job": i, "overrides": overrides, "seed": "${job}"})
    OmegaConf.save(cfg, job / ".hydra" / "config.yaml")
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics))
        write_manifest(job, "complete", config_hash(cfg))
    if failed is not None:
        write_manifest(job, "failed", config_hash(cfg), error=failed)
    return job


def test_table_plot_and_failed_run(tmp_path, capsys):
    _job(tmp_path, 0, ["filter=rgb", "filter.n_particles=50"], {"add_auc": 50.0, "fps": 4.0, "per_object": {"x": 1}})
    _job(tmp_path, 1, ["filter=rgb", "filter.n_particles=100"], {"add_auc": 60.0, "fps": 2.0})
    _job(tmp_path, 2, ["filter=rgbd", "filter.n_particles=50"], {"add_auc": 70.0, "fps": 1.5})
    _job(tmp_path, 3, ["filter=rgbd", "filter.n_particles=100"], failed="RuntimeError: boom\ntraceback")
    _job(tmp_path, 10, ["filter=rgbd", "filter.n_particles=200"])  # never finished
    runs = collect_runs(tmp_path)
    assert [r.path.name for r in runs] == ["0", "1", "2", "3", "10"]
    assert [r.status for r in runs] == ["ok", "ok", "ok", "failed", "incomplete"]
    table = markdown_table(runs, ["add_auc", "fps"])
    lines = table.splitlines()
    assert lines[0] == "| filter | filter.n_particles | add_auc | fps | status |"
    assert lines[2] == "| rgb | 50 | 50 | 4 | ok |"
    assert "failed: RuntimeError: boom" in lines[5] and "traceback" not in lines[5]
    plots = plot_metric(runs, "add_auc", tmp_path / "plots")
    assert {p.name for p in plots} == {"add_auc_vs_filter.png", "add_auc_vs_filter.n_particles.png"}
    assert all(p.stat().st_size > 1000 for p in plots)
    assert main([str(tmp_path), "--metric", "add_auc"]) == 0
    out = capsys.readouterr().out
    assert "2 of 5 runs did not finish" in out
    csv_rows = (tmp_path / "compare.csv").read_text().splitlines()
    assert csv_rows[0].startswith("filter,filter.n_particles,add_auc,fps,")
    assert len(csv_rows) == 6
    # a misspelt metric is refused with the ones the runs have, not plotted or tabulated as empty
    for flag in ("--metric", "--metrics"):
        with pytest.raises(SystemExit) as e:
            main([str(tmp_path), flag, "add_acuc"])
        assert e.value.code == 2
        assert "unknown metric 'add_acuc': the runs of" in capsys.readouterr().err
    assert not list(tmp_path.glob("add_acuc*"))
    assert main([str(tmp_path), "--metrics", "add_auc", "per_object/x"]) == 0  # a nested metric is one of them
    video = tmp_path / "video"  # runs without ground truth have no add_auc: the default plot is no error
    _job(video, 0, ["filter=rgb"], {"fps": 4.0, "n_lost": 0})
    _job(video, 1, ["filter=rgbd"], {"fps": 2.0, "n_lost": 1})
    assert main([str(video)]) == 0 and not list(video.glob("*.png"))


def test_missing_sweep_folder_is_one_line_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        collect_runs(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no Hydra job folders"):
        collect_runs(tmp_path)


def test_killed_rerun_stale_and_corrupt_runs_are_not_trusted(tmp_path):
    from omegaconf import OmegaConf

    from trainers.jobs import config_hash, write_manifest

    ok = _job(tmp_path, 0, ["filter=rgb"], {"add_auc": 50.0})
    killed = _job(tmp_path, 1, ["filter=rgb"], {"add_auc": 50.0})
    write_manifest(killed, "running", "whatever")  # a rerun into the old folder, killed before it finished
    stale = _job(tmp_path, 2, ["filter=rgb"], {"add_auc": 50.0})
    OmegaConf.save(OmegaConf.create({"job": 2, "alpha": 0.9}), stale / ".hydra" / "config.yaml")
    corrupt = _job(tmp_path, 3, ["filter=rgb"], {"add_auc": 50.0})
    (corrupt / "metrics.json").write_text('{"add_auc": 5')  # truncated
    legacy = _job(tmp_path, 4, ["filter=rgb"])
    (legacy / "metrics.json").write_text(json.dumps({"add_auc": 1.0}))  # metrics but no manifest
    runs = collect_runs(tmp_path)
    assert [r.status for r in runs] == ["ok", "incomplete", "stale", "corrupt", "incomplete"]
    assert config_hash(OmegaConf.load(ok / ".hydra" / "config.yaml")) == json.loads((ok / "run.json").read_text())["config_hash"]
    assert main([str(tmp_path)]) == 0


def test_jobs_of_an_earlier_sweep_into_the_same_folder_are_left_out(tmp_path):
    from trainers.jobs import read_manifest, write_manifest

    def sweep(n: int, started_ns: int, auc: float) -> None:
        for i in range(n):
            job = tmp_path / str(i)
            if job.exists():
                import shutil

                shutil.rmtree(job)
            _job(tmp_path, i, ["filter=rgb", f"seed={i}"], {"add_auc": auc})
            m = read_manifest(job)
            write_manifest(job, "complete", m["config_hash"], sweep={"dir": str(tmp_path), "started_ns": started_ns})

    sweep(5, 1_000, auc=10.0)  # seeds 0-4 with an old encoder
    sweep(3, 2_000, auc=60.0)  # then seeds 0-2 into the same folder: jobs 3, 4 are left from the first
    runs = collect_runs(tmp_path)
    assert [r.status for r in runs] == ["ok", "ok", "ok", "superseded", "superseded"]
    assert "60 ± 0 | 3/5" in summary_table(runs, ["add_auc"])  # the means pool only the last sweep's jobs


def test_unreadable_job_files_are_corrupt_runs_not_tracebacks(tmp_path):
    nulled = _job(tmp_path, 0, ["filter=rgb"], {"add_auc": 1.0})
    (nulled / "metrics.json").write_text("null")
    bad_overrides = _job(tmp_path, 1, ["filter=rgb"], {"add_auc": 1.0})
    (bad_overrides / ".hydra" / "overrides.yaml").write_text("- a: [unclosed\n")
    bad_config = _job(tmp_path, 2, ["filter=rgb"], {"add_auc": 1.0})
    (bad_config / ".hydra" / "config.yaml").write_text("key: [unclosed\n")
    _job(tmp_path, "2026-12-18_10-00", ["filter=rgb"], {"add_auc": 2.0})  # a named folder beside numbered ones
    runs = collect_runs(tmp_path)
    assert [r.status for r in runs] == ["corrupt", "corrupt", "corrupt", "ok"]
    assert "not an object" in runs[0].error and "not a YAML list" in runs[1].error and "config.yaml" in runs[2].error
    assert main([str(tmp_path)]) == 0


def test_constant_overrides_go_above_and_replicates_give_mean_and_std(tmp_path):
    for i, (n, seed, auc) in enumerate([(50, 0, 50.0), (50, 1, 54.0), (50, 2, 58.0), (100, 0, 60.0), (100, 1, 70.0)]):
        _job(tmp_path, i, ["filter=rgb", f"paths.models=/m", f"filter.num_particles={n}", f"seed={seed}"],
             {"add_auc": auc})
    _job(tmp_path, 5, ["filter=rgb", "paths.models=/m", "filter.num_particles=100", "seed=2"], failed="boom")
    runs = collect_runs(tmp_path)
    table = markdown_table(runs, ["add_auc"]).splitlines()
    assert table[0] == "constant: filter=rgb, paths.models=/m"
    assert table[2] == "| filter.num_particles | seed | add_auc | status |"
    summary = summary_table(runs, ["add_auc"]).splitlines()
    assert summary[2] == "mean ± std over seed"
    assert summary[4] == "| filter.num_particles | add_auc | n |"
    assert summary[6] == "| 50 | 54 ± 4 | 3/3 |"  # mean 54, sample std 4 (hand-computed)
    assert summary[7] == "| 100 | 65 ± 7.071 | 2/3 |"  # the failed replicate is counted, not averaged
    assert summary_table(runs[:1], ["add_auc"]) is None
