"""trainers.gpu_check in its reduced CPU mode: every check runs and reports figures (no GPU needed)."""

import json

import pytest


@pytest.mark.slow
def test_reduced_gpu_check_runs_every_check_on_the_cpu(tmp_path):
    from trainers.gpu_check import main, preset_network

    report = main(["--reduced", "--out", str(tmp_path)])
    assert report["mode"] == "reduced (CPU)" and report["device"] == "cpu"
    assert report["network"] == "smoke" and preset_network("paper")["channels"] == [128, 256, 256, 512]
    for name in ("renderer", "filter", "codebook", "training"):
        assert not (isinstance(report[name], dict) and "error" in report[name]), (name, report[name])
    assert {(r["variant"], r["particles"]) for r in report["filter"]} == {("rgb", 50), ("rgbd", 50)}
    assert all(r["fps"] > 0 and r["paper_fps"] and r["vs_paper"] is None for r in report["filter"])  # not the paper's net
    assert report["codebook"]["views"] == 8 * 5 * 8 and report["codebook"]["build_s"] > 0
    assert report["training"][0]["steps"] == 4 and report["training"][0]["samples_per_s"] > 0
    saved = json.loads((tmp_path / "gpu_check.json").read_text())
    assert saved["filter"] == report["filter"] and (tmp_path / "gpu_check.md").read_text().startswith("# GPU check")
