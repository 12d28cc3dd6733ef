"""Bad meshes and bad object specs: each is refused with a one-line error naming the file or the key, or
loads with a one-line warning (size); the diameter stays exact and memory-bounded on large hulls."""

import logging
import tracemalloc

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import pdist

from rbpf import objects
from rbpf.objects import ObjectModel, Symmetry, load_object


def _one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text, text
    return text


def _box(tmp_path, extents=(0.1, 0.06, 0.04), name="box.ply", **kwargs):
    path = tmp_path / name
    trimesh.creation.box(extents=extents, **kwargs).export(path)
    return path


# -- a. flat meshes --------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_flat_quad_is_refused_naming_the_file(tmp_path, suffix):
    quad = trimesh.Trimesh(vertices=[[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    path = tmp_path / f"quad{suffix}"
    quad.export(path)
    with pytest.raises(ValueError) as err:
        ObjectModel.load(path)
    text = _one_line(err)
    assert str(path) in text and "flat" in text and "zero thickness" in text and "3D" in text


def test_flat_mesh_in_code_is_refused_naming_the_object():
    tilted = trimesh.Trimesh(vertices=[[0, 0, 0], [0.1, 0.1, 0.1], [0.1, 0.0, 0.1], [0.0, 0.1, 0.0]],
                             faces=[[0, 1, 2], [0, 3, 1]])  # one tilted plane: x − y − z + ... = 0
    assert np.ptp(tilted.vertices, axis=0).min() > 0  # not axis-aligned: the check is not a bounds test
    with pytest.raises(ValueError, match="object 'card'.*flat"):
        ObjectModel.from_mesh(tilted, "card")


def test_thin_but_solid_mesh_loads(tmp_path):
    model = ObjectModel.load(_box(tmp_path, extents=(0.1, 0.1, 0.001)))  # a 1 mm card is a solid
    assert model.diameter == pytest.approx(np.sqrt(0.1**2 + 0.1**2 + 0.001**2))


# -- b. diameter in bounded memory -----------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3, 50, 700, 2500])
def test_max_distance_equals_pdist(n):
    rng = np.random.default_rng(n)
    points = rng.normal(size=(n, 3)) * [0.1, 0.05, 0.02] + rng.uniform(-1, 1, 3)
    assert objects._max_distance(points) == pytest.approx(pdist(points).max(), rel=1e-12)
    assert objects._max_distance(points, budget=7) == pytest.approx(pdist(points).max(), rel=1e-12)  # 1-row blocks


def test_large_hull_diameter_is_exact_in_bounded_memory():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(10_240, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = 0.07
    points = np.concatenate((u, -u)) * radius  # antipodal pairs: the diameter is exactly 2 · radius
    hull = trimesh.convex.convex_hull(points)
    assert len(hull.vertices) >= 20_000
    tracemalloc.start()
    try:
        model = ObjectModel.from_mesh(hull, "sphere", n_points=100)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert abs(model.diameter - 2 * radius) < 1e-9
    assert peak < 200e6  # all pairs (pdist) would take 20480² / 2 · 8 B ≈ 1.7 GB


# -- b2. files that are not meshes ----------------------------------------------------------------------
@pytest.mark.parametrize("name, content", [
    ("pointer.ply", b"version https://git-lfs.github.com/spec/v1\noid sha256:0123\nsize 4096\n"),  # not fetched
    ("random.glb", bytes(range(256))),
    ("empty.obj", b""),
    ("text.obj", b"this is not a mesh\n"),
])
def test_a_file_that_is_not_a_mesh_is_refused_naming_the_file(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError) as err:
        ObjectModel.load(path)
    text = _one_line(err)
    assert str(path) in text and ("cannot read this mesh" in text or "no vertices" in text), text


# -- c. scale and non-finite vertices --------------------------------------------------------------------
@pytest.mark.parametrize("scale", [0.0, -1.0, -0.001, float("nan")])
def test_non_positive_scale_is_refused(tmp_path, scale):
    with pytest.raises(ValueError) as err:
        ObjectModel.load(_box(tmp_path), scale=scale)
    assert "scale" in _one_line(err) and "> 0" in str(err.value)


def test_non_numeric_scale_in_config_names_scale(tmp_path):
    with pytest.raises(ValueError) as err:
        load_object({"name": "x", "path": str(_box(tmp_path)), "scale": "mm"})
    assert "scale" in _one_line(err)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_non_finite_vertices_are_refused_naming_the_file(tmp_path, bad, suffix):
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    vertices = box.vertices.copy()
    vertices[3, 1] = bad
    path = tmp_path / f"broken{suffix}"
    trimesh.Trimesh(vertices, box.faces, process=False).export(path)
    with pytest.raises(ValueError) as err:
        ObjectModel.load(path)  # trimesh alone drops the vertex and its faces without a word
    text = _one_line(err)
    assert str(path) in text and "not finite" in text


def test_non_finite_vertices_in_code_are_refused():
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    box.vertices[0] = np.nan
    with pytest.raises(ValueError, match="object 'nan_box'.*not finite"):
        ObjectModel.from_mesh(box, "nan_box")


# -- d. size warnings ------------------------------------------------------------------------------------
def test_large_extent_warns_with_the_fix(tmp_path, caplog):
    path = _box(tmp_path, extents=(2.5, 1.0, 0.5))  # 2.5 units: a 2.5 m object or a mesh in decimetres?
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        ObjectModel.load(path)
    (record,) = [r for r in caplog.records if "extent" in r.getMessage()]
    text = record.getMessage()
    assert "\n" not in text and str(path) in text and "2.50 m" in text and "scale" in text


def test_tiny_extent_warns_with_the_fix(tmp_path, caplog):
    path = _box(tmp_path)  # a 10 cm box in metres ...
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        ObjectModel.load(path, scale=0.001)  # ... scaled as if it were in millimetres
    (record,) = [r for r in caplog.records if "extent" in r.getMessage()]
    text = record.getMessage()
    assert "\n" not in text and "0.10 mm" in text and "scale: 1.0" in text


def test_plausible_extents_do_not_warn(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="rbpf.objects"):
        ObjectModel.load(_box(tmp_path, extents=(0.9, 0.3, 0.2)))
        ObjectModel.load(_box(tmp_path, extents=(0.006, 0.005, 0.005), name="small.ply"))
    assert not [r for r in caplog.records if "extent" in r.getMessage()]


def test_over_3_m_still_raises(tmp_path):
    with pytest.raises(ValueError, match=r"0.001 if in millimetres \(8.0 cm across\)"):
        ObjectModel.load(_box(tmp_path, extents=(80.0, 60.0, 40.0)))


# -- e. malformed spec keys ------------------------------------------------------------------------------
@pytest.mark.parametrize("spec,key", [
    ({"missing_texture": "ignore"}, "missing_texture"),
    ({"uniform_color": [0.5, 0.5]}, "uniform_color"),
    ({"uniform_color": [0.5, 0.5, 1.5]}, "uniform_color"),
    ({"uniform_color": [255, 0, 0]}, "uniform_color"),
    ({"uniform_color": 0.5}, "uniform_color"),
    ({"uniform_color": ["red", 0, 0]}, "uniform_color"),
    ({"symmetry": "discrete"}, "symmetry"),
    ({"symmetry": {"kind": "mirror"}}, "symmetry.kind"),
    ({"symmetry": {"kind": "discrete", "axes": [0, 0, 1]}}, "symmetry"),
    ({"symmetry": {"kind": "discrete", "axis": [0, 0]}}, "symmetry.axis"),
    ({"symmetry": {"kind": "discrete", "axis": [0, 0, 0]}}, "symmetry.axis"),
    ({"symmetry": {"kind": "discrete", "axis": "z"}}, "symmetry.axis"),
    ({"symmetry": {"kind": "continuous", "axis": 1.0}}, "symmetry.axis"),
    ({"symmetry": {"kind": "discrete", "order": 1}}, "symmetry.order"),
    ({"symmetry": {"kind": "discrete", "order": 2.5}}, "symmetry.order"),
    ({"symmetry": {"kind": "discrete", "order": "two"}}, "symmetry.order"),
    ({"symmetry": {"kind": "discrete", "centre": [0.0, 0.0]}}, "symmetry.centre"),
    ({"symmetry": {"kind": "continuous", "centre": "origin"}}, "symmetry.centre"),
    ({"recentre": "yes"}, "recentre"),
    ({"colour": [1, 0, 0]}, "unknown keys"),
])
@pytest.mark.parametrize("with_path", [False, True])
def test_malformed_spec_names_the_key(tmp_path, spec, key, with_path):
    path = str(_box(tmp_path)) if with_path else None
    with pytest.raises(ValueError) as err:
        load_object({"name": "x", "path": path, **spec})
    assert key in _one_line(err)


def test_well_formed_symmetry_specs_still_load():
    assert Symmetry.from_spec({"kind": "none"}).kind == "none"
    sym = Symmetry.from_spec({"kind": "discrete", "axis": [0, 0, 1], "order": 3, "centre": [0.0, 0.01, 0.0]})
    assert sym.transforms.shape == (3, 4, 4)
    assert Symmetry.from_spec({"kind": "continuous", "axis": (1, 0, 0)}).kind == "continuous"


def test_a_mesh_far_off_its_origin_is_refused_without_recentre(tmp_path):
    """An origin farther from the mesh than its diameter (here 1 m off a 12.3 cm box) puts the object outside
    every codebook view (centred on the origin): refused in one line naming the fix, instead of a warning and
    a codebook of black views (found 2026-12-25); ``recentre`` loads it."""
    path = tmp_path / "far.ply"
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    box.apply_translation((1.0, 0.0, 0.0))
    box.export(path)
    with pytest.raises(ValueError, match=r"far\.ply: mesh origin lies 100\.0 cm .* more than its 12\.3 cm "
                                         r"diameter.*set `object\.recentre=true`") as e:
        load_object({"name": "far", "path": str(path)})
    _one_line(e)
    model = load_object({"name": "far", "path": str(path), "recentre": True})
    assert model.diameter == pytest.approx(np.linalg.norm((0.1, 0.06, 0.04)), rel=1e-6)
    near = tmp_path / "near.ply"  # half its diameter off: loads, with the warning
    trimesh.creation.box(extents=(0.1, 0.06, 0.04)).apply_translation((0.06, 0.0, 0.0)).export(near)
    assert load_object({"name": "near", "path": str(near)}).diameter > 0.12
