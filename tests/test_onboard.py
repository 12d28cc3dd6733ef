"""trainers.onboard end to end on the built-in object (smoke preset): object config, contact sheet, training,
lookup, rgb + rgbd check tracking, one report; and the origin check on a shifted mesh."""

import json
import shlex
from pathlib import Path

import numpy as np
import pytest
import trimesh


@pytest.mark.slow
def test_onboard_the_builtin_object_end_to_end(tmp_path):
    from trainers.onboard import main

    repo_sequences = Path(__file__).resolve().parents[1] / "outputs" / "sequences" / "onboard_check"
    listing = lambda: sorted(repo_sequences.iterdir()) if repo_sequences.is_dir() else []
    before = listing()  # an older version's leftovers, if any
    code = main(["mesh=default", "name=onboard_check", "preset=smoke", "frames=12", f"paths.outputs={tmp_path}",
                 "codebook.grid_step_deg=30", "codebook.eval_n=16", "--object-dir", str(tmp_path / "objects")])
    assert code == 0
    out = tmp_path / "onboard" / "onboard_check"  # under paths.outputs without --out
    summary = json.loads((out / "onboard.json").read_text())
    assert summary["report"] == str(out / "report.md")
    # the check sequences follow paths.outputs too (found 2026-12-25: they went into the repo's outputs/)
    assert any((tmp_path / "sequences" / "onboard_check").iterdir()) and listing() == before
    assert set(summary["tracking"]) == {"rgb", "rgbd"} and summary["lookup"]["clean"] is not None
    assert all(np.isfinite(m["add_auc"]) for m in summary["tracking"].values())
    report = (out / "report.md").read_text()
    assert "## Track a real video of it" in report and report.rstrip().endswith("(see the README).")
    assert "data=video" in report
    # the printed command resolves the object though its config lies outside conf/object (the report names
    # the mesh settings instead of a config name Hydra cannot find), and points at the trained models
    from conftest import compose

    command = next(line for line in report.splitlines() if line.startswith("python -m trainers.track "))
    placeholders = ("data=", "data.path=", "data.intrinsics=", "boxes.first=")  # the user's clip and box
    cfg = compose("track", [a for a in shlex.split(command)[3:] if not a.startswith(placeholders)])
    assert cfg.object.name == "onboard_check" and cfg.object.path is None and cfg.object.recentre is False
    assert cfg.paths.models == summary["models"] and cfg.boxes.source == "first"
    for png in ("contact_sheet.png", "error_over_frames.png"):
        assert (out / png).stat().st_size > 5000
    spec = (tmp_path / "objects" / "onboard_check.yaml").read_text()
    assert "name: onboard_check" in spec and "recentre: false" in spec
    from rbpf.api import Tracker  # the report's Python line works as printed: the object config file as obj

    assert f'Tracker.load("{summary["models"]}", obj="{summary["object_config"]}")' in report
    tracker = Tracker.load(summary["models"], obj=summary["object_config"])
    assert tracker.object.name == "onboard_check"


def test_a_shifted_mesh_is_recentred_and_said_so(tmp_path, caplog):
    import logging

    from trainers.onboard import object_spec

    box = trimesh.creation.box((0.1, 0.06, 0.04))
    box.apply_translation((0.06, 0.0, 0.0))  # the origin 6 cm from the box centre (> 0.1 × the 12.9 cm diameter)
    path = tmp_path / "shifted.ply"
    box.export(path)
    with caplog.at_level(logging.INFO):
        spec, notes = object_spec({"mesh": str(path), "missing_texture": "uniform"})
    assert spec["recentre"] is True and any("re-centred: the origin lay 6.0 cm" in n for n in notes)
    assert not any("set `object.recentre=true`" in n for n in notes)  # done, so not suggested as well
    assert "mesh check: re-centred: the origin lay 6.0 cm" in caplog.text
    assert "object.recentre=true" not in caplog.text  # nor printed while the mesh was checked
    kept, _ = object_spec({"mesh": str(path), "recentre": "false", "missing_texture": "uniform"})
    assert kept["recentre"] is False
    with pytest.raises(ValueError, match="recentre must be auto, true or false"):
        object_spec({"mesh": str(path), "recentre": "maybe"})


def test_bad_numbers_are_refused_before_any_training(tmp_path, monkeypatch, capsys):
    import trainers.train
    from trainers.onboard import main, object_spec

    monkeypatch.setattr(trainers.train, "train", lambda *a, **k: pytest.fail("trained before checking frames="))
    assert main(["mesh=default", "frames=sixty", "--out", str(tmp_path / "o"), "--object-dir", str(tmp_path / "c")]) == 1
    assert capsys.readouterr().err == "onboard: ValueError: frames= must be an integer > 1, got 'sixty'\n"
    assert not (tmp_path / "o").exists()  # nothing written either
    with pytest.raises(ValueError, match=r"^scale= must be a number > 0.0, got 'abc'"):
        object_spec({"mesh": "default", "scale": "abc"})
    with pytest.raises(ValueError, match=r"scale= must be a number > 0.0, got '-1'"):
        object_spec({"mesh": "default", "scale": "-1"})


def test_a_mesh_far_off_its_origin_is_recentred_not_refused(tmp_path):
    """An origin farther than the diameter is refused by load_object without recentre; onboarding measures the
    mesh re-centred then, and re-centres it (``recentre=auto``) unless told not to."""
    from rbpf.objects import FarOriginError
    from trainers.onboard import object_spec

    box = trimesh.creation.box((0.1, 0.06, 0.04))
    box.apply_translation((0.5, 0.0, 0.0))  # 50 cm off a 12.3 cm box
    path = tmp_path / "far.ply"
    box.export(path)
    spec, notes = object_spec({"mesh": str(path), "missing_texture": "uniform"})
    assert spec["recentre"] is True and any("re-centred: the origin lay 50.0 cm" in n for n in notes)
    with pytest.raises(FarOriginError, match="more than its 12.3 cm diameter"):
        object_spec({"mesh": str(path), "recentre": "false", "missing_texture": "uniform"})
