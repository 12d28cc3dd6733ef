"""End to end: the demo's orchestration (train → codebook → sequence → three variants → report) at the smoke
preset on a few frames, everything written under a temporary folder."""

import json

from trainers.demo import main, report_table


def test_report_table_formats_hand_values():
    table = report_table({"rgb": {"add_auc": 51.234, "adds_auc": 70.0, "add_acc_10": 0.25, "rot_err_deg": 12.5,
                                  "trans_err_cm": 1.0, "n_lost": 2, "reinit_count": 1, "fps": float("nan")}})
    row = table.splitlines()[2]
    assert row == "| rgb | 51.23 | 70.00 | 25.0 % | 12.50 | 1.00 | 2 | 1 | – |"


def test_demo_smoke_end_to_end(tmp_path):
    out = tmp_path / "demo"
    paths = f"paths.outputs={tmp_path}"
    grid = "codebook.grid_step_deg=30"  # the smoke preset's 15° grid costs 30 s of renders here
    code = main(["--preset", "smoke", "--out", str(out), "--train", paths, grid,
                 "--track", paths, "track.max_frames=6", "data.n_frames=6", "data.full_occlusion=[]",
                 "data.width=320", "data.height=240", "data.fx=286.2", "data.fy=286.8"])
    assert code == 0
    report = (out / "report.md").read_text()
    for variant in ("single_frame", "rgb", "rgbd"):
        assert f"| {variant} |" in report
        assert (out / "runs" / variant / "estimates.csv").is_file()
    for name in ("auc_add.png", "overlay.gif", "rotation_distribution.png"):
        assert (out / name).stat().st_size > 1000, name
        assert name in report
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["variants"]) == {"single_frame", "rgb", "rgbd"}
    # a second run reuses the cached encoder (same provenance key) instead of training again
    assert main(["--preset", "smoke", "--out", str(out), "--variants", "rgb", "--train", paths, grid,
                 "--track", paths, "track.max_frames=3", "data.n_frames=6", "data.full_occlusion=[]",
                 "data.width=320", "data.height=240", "data.fx=286.2", "data.fy=286.8"]) == 0
    assert "Reused the cached encoder" in (out / "report.md").read_text()
