import json
from pathlib import Path

import pytest

from trainers.compare import collect_runs, main, markdown_table, plot_metric


def _job(root: Path, i: int, overrides: list[str], metrics=None, failed: str | None = None) -> Path:
    job = root / str(i)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics))
    if failed is not None:
        (job / "status.json").write_text(json.dumps({"status": "failed", "error": failed}))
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


def test_missing_sweep_folder_is_one_line_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        collect_runs(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no Hydra job folders"):
        collect_runs(tmp_path)
