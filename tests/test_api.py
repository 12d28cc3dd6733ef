"""The streaming Python API (rbpf.Tracker): 20 frames of the test sequence tracked from a script that never
imports Hydra, poses compared with the ground truth; the result type and the bad-input errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

SCRIPT = """
import json, sys
import numpy as np
from rbpf import Tracker
from datamodules.bop import BopSequence

scene, models, variant = sys.argv[1:4]
seq = BopSequence.from_scene_dir(scene, obj_id=1)
out = {"t_err": [], "lost": [], "rows": 0}
with Tracker.load(models, variant=variant, num_particles=50, init_hypotheses=100) as tracker:
    for i in range(20):
        frame = seq[i]
        gt = frame.annotation(1)
        result = tracker.step(frame.image, frame.intrinsics.K, depth=frame.depth, box=gt.box if i == 0 else None)
        out["rows"] += result.R is not None
        out["lost"].append(result.lost)
        out["t_err"].append(float(np.linalg.norm(result.t - gt.pose[:3, 3])))
        assert np.allclose(result.R @ result.R.T, np.eye(3), atol=1e-5) and result.pose.shape == (4, 4)
out["hydra_imported"] = sorted(m for m in sys.modules if m.split(".")[0] in ("hydra", "omegaconf"))
print(json.dumps(out))
"""


def _scene(sequence_cache: Path) -> Path:
    return next(sequence_cache.rglob("sequence_config.json")).parent


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["rgb", "rgbd"])
def test_python_api_tracks_twenty_frames_without_hydra(trained_models, sequence_cache, variant):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(_scene(sequence_cache)), str(trained_models), variant],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["hydra_imported"] == []
    assert out["rows"] == 20
    # measured (fixture encoder, 50 particles): median translation error 1.4 cm rgb, 0.9 cm rgbd; floor 4 cm
    assert np.median(out["t_err"]) < 0.04, out["t_err"]


def test_result_and_bad_inputs(trained_models):
    from rbpf import Tracker, TrackResult

    res = TrackResult(np.eye(3), np.array([0.0, 0.0, 0.5]), False, 0.9)
    assert res.ok and res.pose[2, 3] == 0.5 and not TrackResult(None, None, False, None).ok
    with pytest.raises(ValueError, match="unknown keys"):
        Tracker.load(trained_models, num_particle=10)
    with pytest.raises(ValueError, match="needs a pose source"):
        Tracker.load(trained_models, variant="plusplus")
    with pytest.raises(FileNotFoundError, match="encoder.pt"):
        Tracker.load(trained_models.parent / "nothing_here")
    tracker = Tracker.load(trained_models, num_particles=8, init_hypotheses=8)
    image = np.zeros((120, 160, 3), np.uint8)
    K = [[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]]
    first = tracker.step(image, K)  # no box yet: nothing to report
    assert first.R is None and first.score is None
    with pytest.raises(ValueError, match="uint8"):
        tracker.step(image.astype(np.float32), K, box=(40, 30, 100, 90))
    assert tracker.step(image, K, box=(40, 30, 100, 90)).R is not None
    tracker.reset()
    assert tracker.step(image, K).R is None


def test_load_models_gives_an_older_codebook_its_object_s_diameter(trained_models, tmp_path):
    """A codebook saved before it kept the object's diameter: rbpf.api.load_models, which checked its key against
    the object, fills it in, so a PoseRBPF built on it directly reads the views' fill (0.8, the cpu preset's)."""
    import shutil

    from rbpf.api import load_models
    from rbpf.codebook import Codebook
    from rbpf.filter import FilterConfig, PoseRBPF
    from rbpf.objects import default_object

    book = Codebook.load(trained_models / "codebook.pt")
    book.meta.pop("diameter", None)
    book.save(tmp_path / "codebook.pt")
    shutil.copy(trained_models / "encoder.pt", tmp_path / "encoder.pt")
    assert Codebook.load(tmp_path / "codebook.pt").view_fill is None
    encoder, loaded = load_models(tmp_path, default_object())
    assert loaded.meta["diameter"] == default_object().diameter and loaded.view_fill == pytest.approx(0.8)
    assert PoseRBPF(FilterConfig(num_particles=4), encoder, loaded).box_fill == pytest.approx(0.8)


def test_models_of_another_mesh_name_the_mesh_not_the_name(trained_models, tmp_path):
    """The codebook's key holds the mesh (file, scale, recentre) and the encoder, not the object's name: another
    name alone loads; another mesh is refused saying so (the message blamed the name: found 2026-12-25)."""
    import trimesh

    from rbpf.api import load_models
    from rbpf.codebook import CodebookMismatchError
    from rbpf.objects import load_object

    load_models(trained_models, load_object({"name": "renamed", "path": None}))
    trimesh.creation.box(extents=(0.1, 0.06, 0.04)).export(tmp_path / "box.ply")
    box = load_object({"name": "box", "path": str(tmp_path / "box.ply"), "missing_texture": "uniform"})
    with pytest.raises(CodebookMismatchError, match=r"built for object 'default' and this is 'box': the name "
                                                    r"does not count, but its mesh file, scale or recentre"):
        load_models(trained_models, box)
