"""Object models: loading, unit and texture checks, default object geometry, symmetry, config specs."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from rbpf.camera import Intrinsics
from rbpf.objects import (
    REPO_ROOT,
    MissingTextureError,
    ObjectModel,
    Symmetry,
    default_object,
    distractor_objects,
    load_object,
    read_object_config,
)

ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
YCB = ASSETS / "ycb_models"
needs_assets = pytest.mark.skipif(not ASSETS.is_dir(), reason=f"shared test assets not found at {ASSETS}")


def _conf(name):
    return yaml.safe_load((REPO_ROOT / "conf" / "object" / f"{name}.yaml").read_text())


@pytest.fixture(scope="module")
def toy():
    return default_object()


def test_default_object_geometry(toy):
    assert 0.10 <= toy.diameter <= 0.20
    assert toy.textured and isinstance(toy.mesh.visual, trimesh.visual.TextureVisuals)
    assert np.linalg.norm(toy.mesh.centroid) < 1e-6  # origin at the surface centroid
    assert toy.points.shape == (2000, 3) and toy.points.dtype == np.float32
    # Diameter is the brute-force largest vertex distance; points lie on the surface.
    assert toy.diameter == pytest.approx(pdist(np.unique(toy.mesh.vertices, axis=0)).max(), abs=1e-9)
    pts = toy.points[:50].astype(np.float64)
    tris = np.tile(toy.mesh.triangles, (len(pts), 1, 1))
    closest = trimesh.triangles.closest_point(tris, np.repeat(pts, len(toy.mesh.faces), axis=0))
    dist = np.linalg.norm(closest - np.repeat(pts, len(toy.mesh.faces), axis=0), axis=1).reshape(len(pts), -1)
    assert dist.min(1).max() < 1e-6
    np.testing.assert_allclose(toy.bbox[0], toy.mesh.vertices.min(0))
    assert default_object().digest == toy.digest  # deterministic


def test_default_object_is_asymmetric(toy):
    tree = cKDTree(toy.points)
    for axis in np.eye(3):
        for angle in (np.pi / 2, np.pi):
            R = trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]
            assert tree.query(toy.points @ R.T)[0].mean() > 5e-3
    from rbpf.render import Renderer

    # Rendered silhouettes 180° apart about each body axis differ substantially.
    K = Intrinsics(200.0, 200.0, 63.5, 63.5, 128, 128)
    with Renderer() as renderer:
        for axis in np.eye(3):
            masks = []
            for angle in (0.0, np.pi):
                T = trimesh.transformations.rotation_matrix(angle, axis)
                T = trimesh.transformations.rotation_matrix(0.7, (1, 1, 0)) @ T
                T[2, 3] = 0.45
                masks.append(renderer.render([(toy, T)], K, depth_only=True).mask)
            iou = (masks[0] & masks[1]).sum() / (masks[0] | masks[1]).sum()
            assert iou < 0.8


def test_mm_mesh_raises_scale_error(tmp_path):
    box = trimesh.creation.box(extents=(80.0, 60.0, 40.0))  # millimetres
    path = tmp_path / "box_mm.ply"
    box.export(path)
    with pytest.raises(ValueError, match=r"80.0 m after scale 1.0, .* 0.01 if it is in centimetres \(80.0 cm across\), "
                                         r"0.001 if in millimetres \(8.0 cm across\)"):
        ObjectModel.load(path)
    cm = trimesh.creation.box(extents=(12.0, 8.0, 6.0))  # a 12 cm box in centimetres: the fix is 0.01, not 0.001
    cm.export(tmp_path / "box_cm.ply")
    with pytest.raises(ValueError, match=r"0.01 if it is in centimetres \(12.0 cm across\), 0.001 if in millimetres "
                                         r"\(1.2 cm across\)"):
        ObjectModel.load(tmp_path / "box_cm.ply")
    model = ObjectModel.load(path, scale=0.001, uniform_color=(0.2, 0.4, 0.6))
    assert model.diameter == pytest.approx(np.sqrt(0.08**2 + 0.06**2 + 0.04**2))
    assert not model.textured
    np.testing.assert_array_equal(model.mesh.visual.vertex_colors[0], [51, 102, 153, 255])
    same = dict(uniform_color=(0.2, 0.4, 0.6))
    assert ObjectModel.load(path, scale=0.0005, **same).digest != model.digest
    assert ObjectModel.load(path, scale=0.001, **same).digest == model.digest
    assert ObjectModel.load(path, scale=0.001).digest != model.digest  # colours are part of the key


def test_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.obj"):
        ObjectModel.load(tmp_path / "nothing.obj")
    (tmp_path / "mesh.stl").write_text("solid x\nendsolid x\n")
    with pytest.raises(ValueError, match="unsupported"):
        ObjectModel.load(tmp_path / "mesh.stl")
    with pytest.raises(ValueError, match="unknown keys"):
        load_object({"name": "x", "path": None, "colour": 1})
    with pytest.raises(ValueError, match="symmetry.kind"):
        Symmetry.from_spec({"kind": "mirror"})


def test_symmetry_from_spec():
    sym = Symmetry.from_spec({"kind": "discrete", "axis": [0, 0, 2], "order": 4, "centre": [0.01, 0.02, 0.0]})
    assert sym.transforms.shape == (4, 4, 4)
    np.testing.assert_allclose(sym.transforms[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(sym.transforms[1][:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(sym.transforms[2] @ [0.01, 0.02, 0.5, 1.0], [0.01, 0.02, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(sym.transforms[2] @ [0.0, 0.0, 0.0, 1.0], [0.02, 0.04, 0.0, 1.0], atol=1e-12)
    # several axes: the identity and the turns about each (a box: 180° about x, y and z)
    box = Symmetry.from_spec({"kind": "discrete", "axis": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "order": 2})
    np.testing.assert_allclose(box.transforms[:, :3, :3], [np.eye(3), np.diag([1, -1, -1]), np.diag([-1, 1, -1]),
                                                           np.diag([-1, -1, 1])], atol=1e-12)
    square = Symmetry.from_spec({"kind": "discrete", "axis": [[0, 0, 1], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -1, 0]],
                                 "order": [4, 2, 2, 2, 2]})
    assert len(square.transforms) == 8  # a square prism: 4 turns about its axis, 4 half-turns across it
    with pytest.raises(ValueError, match="one per axis"):
        Symmetry.from_spec({"kind": "discrete", "axis": [[0, 0, 1], [1, 0, 0]], "order": [4]})
    with pytest.raises(ValueError, match=r"symmetry.axis\[1\] must be a non-zero 3-vector"):
        Symmetry.from_spec({"kind": "discrete", "axis": [[1, 0, 0], [0, 0]], "order": 2})
    cont = Symmetry.from_spec({"kind": "continuous", "axis": [0, 1, 0]})
    assert cont.kind == "continuous" and np.allclose(cont.axis, [0, 1, 0])
    assert Symmetry.from_spec(None).kind == "none"


def test_distractors_are_deterministic_and_sized():
    a = distractor_objects(np.random.default_rng(5), 12)
    b = distractor_objects(np.random.default_rng(5), 12)
    assert [m.digest for m in a] == [m.digest for m in b]
    for m in a:
        assert 0.02 <= m.mesh.extents.min() and m.mesh.extents.max() <= 0.08 + 1e-9
        assert m.textured


def test_default_config(toy):
    model = load_object(_conf("default"))
    assert model.digest == toy.digest and model.name == "default"
    assert load_object({**_conf("default"), "textured": False}).textured is False


def test_an_object_config_file_loads_as_its_mapping_and_a_hydra_one_is_refused(toy, tmp_path):
    from rbpf.api import Tracker

    path = REPO_ROOT / "conf" / "object" / "default.yaml"
    assert read_object_config(path) == _conf("default")
    assert Tracker._object(path).digest == toy.digest  # what the onboard report's Python line passes
    assert Tracker._object(str(path)).name == "default"
    with pytest.raises(ValueError, match=r"bop\.yaml is a Hydra config .*_target_"):
        read_object_config(REPO_ROOT / "conf" / "object" / "bop.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"list\.yaml: expected a mapping of object keys"):
        read_object_config(tmp_path / "list.yaml")
    with pytest.raises(FileNotFoundError, match=r"missing .*nope\.yaml: expected an object config"):
        Tracker._object(tmp_path / "nope.yaml")


@needs_assets
def test_foam_brick_missing_texture():
    path = YCB / "061_foam_brick" / "textured_simple_reoriented.obj"
    with pytest.raises(MissingTextureError, match="texture_map.png.*missing_texture: uniform"):
        ObjectModel.load(path)
    model = ObjectModel.load(path, missing_texture="uniform", uniform_color=(1.0, 0.0, 0.0))
    assert not model.textured
    np.testing.assert_array_equal(np.unique(model.mesh.visual.vertex_colors, axis=0), [[255, 0, 0, 255]])


def _half_way_mismatch(model, tree) -> float:
    """Mean surface mismatch after half of the first symmetry turn, about the same axis and centre."""
    from scipy.spatial.transform import Rotation

    S = model.symmetry.transforms[1]
    half = Rotation.from_matrix(S[:3, :3]).as_rotvec() / 2
    R = Rotation.from_rotvec(half).as_matrix()
    c = np.linalg.lstsq(np.eye(3) - S[:3, :3], S[:3, 3], rcond=None)[0]  # a point on the axis
    return float(tree.query((model.points - c) @ R.T + c)[0].mean())


@needs_assets
def test_foam_brick_config_symmetry_maps_brick_onto_itself(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # relative config paths resolve against the repo root
    model = load_object(_conf("foam_brick"))  # recentred: the symmetry moves with the mesh
    assert model.symmetry.kind == "discrete" and len(model.symmetry.transforms) == 8
    tree = cKDTree(model.points)
    for S in model.symmetry.transforms[1:]:  # measured 1.7–2.3 mm mean mismatch after each turn
        assert tree.query(model.points @ S[:3, :3].T + S[:3, 3])[0].mean() < 3e-3
    assert _half_way_mismatch(model, tree) > 3.5e-3  # half of the first turn is none (measured 3.8–4.3 mm)


@needs_assets
@pytest.mark.parametrize("name, n", [("gelatin_box", 4), ("mustard", 2)])
def test_untextured_box_and_bottle_symmetries_map_the_mesh_onto_itself(monkeypatch, tmp_path, name, n):
    monkeypatch.chdir(tmp_path)
    model = load_object(_conf(name))  # recentred: the symmetry moves with the mesh
    assert model.symmetry.kind == "discrete" and len(model.symmetry.transforms) == n
    tree = cKDTree(model.points)
    for S in model.symmetry.transforms[1:]:  # measured 1.7–2.4 mm mean mismatch after each turn
        assert tree.query(model.points @ S[:3, :3].T + S[:3, 3])[0].mean() < 3e-3
    assert _half_way_mismatch(model, tree) > 3.5e-3  # half of the first turn is none (measured 3.8–4.3 mm)


@needs_assets
def test_textured_assets_load():
    banana = load_object(_conf("banana"))
    assert banana.textured and banana.name == "011_banana"
    assert 0.18 < banana.diameter < 0.21
    fuze = load_object(_conf("fuze"))
    assert fuze.textured and fuze.diameter == pytest.approx(0.22, abs=0.01)


@needs_assets
@pytest.mark.parametrize("name", ["gelatin_box", "power_drill", "mustard"])
def test_textureless_configs_load(name):
    spec = _conf(name)
    model = load_object(spec)
    assert not model.textured and model.name == spec["name"]
    assert 0.05 < model.diameter < 0.3
