"""Object models: meshes with texture or vertex colours, metric points, diameter and symmetry metadata.

Convention:
    Metres, object frame as stored in the mesh file (after ``scale``); with ``recentre`` the model frame is
    that frame moved to the mesh's bounding-box centre ``c`` (``x_model = x_mesh − c``, ``c`` recorded as
    :attr:`ObjectModel.origin_offset`; :func:`pose_to_model_frame` / :func:`pose_to_mesh_frame` convert
    poses). Texture coordinates follow trimesh (``(0, 0)`` at the bottom-left of the image). Symmetry
    transforms are 4×4 object-frame transforms ``S`` with ``model(S · x) == model(x)``, the identity first
    (BOP convention); they are metadata for the metrics and never change rendering.
"""

from __future__ import annotations

import colorsys
import hashlib
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

__all__ = [
    "MissingTextureError",
    "FarOriginError",
    "Symmetry",
    "ObjectModel",
    "default_object",
    "distractor_objects",
    "load_object",
    "read_object_config",
    "OBJECT_CONFIG_SUFFIXES",
    "pose_to_mesh_frame",
    "pose_to_model_frame",
    "resolve_path",
    "REPO_ROOT",
]

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
_MAX_EXTENT_M = 3.0  # above: refused (almost surely millimetres)
_LARGE_EXTENT_M = 1.0  # above (up to _MAX_EXTENT_M): a warning
_SMALL_EXTENT_M = 0.005  # below: a warning (a metre mesh scaled by 0.001?)
_ORIGIN_WARN_SHARE = 0.1  # warn when the origin lies farther than this share of the diameter from the box centre
_ORIGIN_REFUSE_SHARE = 1.0  # and refuse beyond this share without recentre: the canonical view (the diameter filling
                            # 0.8 of its side, centred on the origin) then misses the object (most offset shipped:
                            # the fuze bottle's 0.51)
#: File suffixes read as an object config (``conf/object/*.yaml``) rather than as a mesh.
OBJECT_CONFIG_SUFFIXES = (".yaml", ".yml", ".json")
_SPEC_KEYS = {"name", "path", "scale", "missing_texture", "uniform_color", "symmetry", "textured", "recentre"}


class MissingTextureError(FileNotFoundError):
    """A mesh names a texture image (e.g. an .obj's ``map_Kd``) that does not exist."""


class FarOriginError(ValueError):
    """A mesh loaded without ``recentre`` whose origin lies farther than its diameter from it (the codebook views,
    centred on the origin, would miss the object)."""


def _rotation_about(axis: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ centre
    return T


def pose_to_model_frame(T_mesh: np.ndarray, offset) -> np.ndarray:
    """Object-to-camera pose(s) of the mesh file's frame → the recentred model's frame.

    With ``x_model = x_mesh − c``, a camera point ``R x_mesh + t = R x_model + (t + R c)``: the rotation
    stays and the translation becomes ``t + R c``.

    Args:
        T_mesh: object-to-camera pose(s) of the mesh file's frame.
        offset: ``c``, the model origin in the mesh file's frame (:attr:`ObjectModel.origin_offset`, metres).

    Returns:
        the pose(s) of the model frame (a new array).

    Shape: T_mesh (4, 4) or (..., 4, 4); offset (3,) → like T_mesh, float64
    """
    T = np.array(T_mesh, dtype=np.float64)
    T[..., :3, 3] += T[..., :3, :3] @ np.asarray(offset, dtype=np.float64)
    return T


def pose_to_mesh_frame(T_model: np.ndarray, offset) -> np.ndarray:
    """Inverse of :func:`pose_to_model_frame`: the translation becomes ``t − R c``.

    Args:
        T_model: object-to-camera pose(s) of the model frame.
        offset: ``c``, the model origin in the mesh file's frame (:attr:`ObjectModel.origin_offset`, metres).

    Returns:
        the pose(s) of the mesh file's frame (a new array).

    Shape: T_model (4, 4) or (..., 4, 4); offset (3,) → like T_model, float64
    """
    T = np.array(T_model, dtype=np.float64)
    T[..., :3, 3] -= T[..., :3, :3] @ np.asarray(offset, dtype=np.float64)
    return T


@dataclass(frozen=True)
class Symmetry:
    """Symmetry of an object (metadata for the metrics only).

    Args:
        kind: ``'none'``, ``'discrete'`` or ``'continuous'``.
        transforms: discrete symmetry transforms, identity first (``[identity]`` for ``'none'``).
        axis: unit axis of a continuous symmetry (object frame), else None.
        centre: a point on the symmetry axis (object frame, metres).

    Shape: transforms (K, 4, 4); axis (3,); centre (3,)
    """

    kind: str = "none"
    transforms: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    axis: np.ndarray | None = None
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_spec(cls, spec: Mapping | None) -> "Symmetry":
        """Build from a config mapping ``{kind, axis, order (discrete), centre (optional)}`` or None.

        ``order: n`` gives the n rotations by ``2πk/n`` about ``axis`` through ``centre``. A discrete ``axis``
        may also be a list of axes, with one ``order`` for all or a list of one per axis: the identity and the
        rotations about each of them (list every axis of the group: a box with three different sides, ``order:
        2`` about its three axes, has 4 transforms; a square prism, order 4 about its long axis and 2 about
        four axes across it, 8).

        Raises:
            ValueError: a malformed spec; the one-line message names the key (``symmetry.<key>``).
        """
        if spec is None:
            return cls()
        if not isinstance(spec, Mapping):
            raise ValueError(f"symmetry must be null or a mapping {{kind, axis, order, centre}}, got {spec!r}")
        unknown = set(spec) - {"kind", "axis", "order", "centre"}
        if unknown:
            raise ValueError(f"symmetry: unknown keys {sorted(unknown)}; expected a subset of "
                             "['axis', 'centre', 'kind', 'order']")
        kind = spec.get("kind", "none")
        if kind == "none":
            return cls()
        if kind not in ("discrete", "continuous"):
            raise ValueError(f"symmetry.kind must be 'none', 'discrete' or 'continuous', got {kind!r}")
        raw = spec.get("axis", (0.0, 0.0, 1.0))
        several = kind == "discrete" and isinstance(raw, Sequence) and len(raw) > 0 and \
            all(isinstance(a, Sequence) and not isinstance(a, str) for a in raw)
        axes = []
        for i, a in enumerate(raw if several else [raw]):
            key = f"symmetry.axis[{i}]" if several else "symmetry.axis"
            axis = _vector3(a, key, "a non-zero 3-vector")
            if not np.linalg.norm(axis) > 0:
                raise ValueError(f"{key} must be a non-zero 3-vector, got {list(axis)}")
            axes.append(axis / np.linalg.norm(axis))
        centre = _vector3(spec.get("centre", (0.0, 0.0, 0.0)), "symmetry.centre", "3 numbers (metres)")
        if kind == "continuous":
            return cls("continuous", np.eye(4)[None], axes[0], centre)
        order = spec.get("order", 2)
        orders = list(order) if isinstance(order, Sequence) and not isinstance(order, str) else [order] * len(axes)
        if len(orders) != len(axes) or any(isinstance(o, bool) or not isinstance(o, (int, np.integer)) or o < 2
                                           for o in orders):
            raise ValueError(f"symmetry.order must be an integer >= 2 (or one per axis) for a discrete symmetry, "
                             f"got {order!r} for {len(axes)} axes")
        transforms = [np.eye(4)] + [_rotation_about(axis, 2 * np.pi * k / o, centre) for axis, o in zip(axes, orders)
                                    for k in range(1, o)]
        return cls("discrete", np.stack(transforms), None, centre)

    def shifted(self, offset: np.ndarray) -> "Symmetry":
        """The same symmetry in the frame whose origin is ``offset`` (``x' = x − c``): ``S' = T(−c) S T(c)``."""
        if self.kind == "none":
            return self
        c = np.asarray(offset, dtype=np.float64)
        to_old, to_new = np.eye(4), np.eye(4)
        to_old[:3, 3], to_new[:3, 3] = c, -c
        return Symmetry(self.kind, to_new @ self.transforms @ to_old, self.axis, self.centre - c)


def _vector3(value, key: str, what: str) -> np.ndarray:
    """``value`` as a finite float64 3-vector, or a one-line ValueError naming ``key``."""
    try:
        vector = np.asarray(list(value), dtype=np.float64)
    except (TypeError, ValueError):
        vector = None
    if vector is None or vector.shape != (3,) or not np.isfinite(vector).all():
        raise ValueError(f"{key} must be {what}, got {value!r}")
    return vector


def _check_options(missing_texture: str, uniform_color) -> tuple[float, float, float]:
    """Validate ``missing_texture`` and ``uniform_color``; returns the colour as an RGB tuple."""
    if missing_texture not in ("error", "uniform"):
        raise ValueError(f"missing_texture must be 'error' or 'uniform', got {missing_texture!r}")
    try:
        rgb = np.asarray(list(uniform_color), dtype=np.float64)
    except (TypeError, ValueError):
        rgb = None
    if rgb is None or rgb.shape != (3,) or not ((rgb >= 0) & (rgb <= 1)).all():
        raise ValueError(f"uniform_color must be 3 numbers in [0, 1] (RGB), got {uniform_color!r}")
    return tuple(float(c) for c in rgb)


def _max_distance(points: np.ndarray, budget: int = 2**22) -> float:
    """Largest distance between two of ``points``: pdist's maximum in bounded memory.

    Blocks of rows are compared against the points from the block's first row on (each pair once), with
    squared distances from one matrix product (``|a|² + |b|² − 2 a·b``, one block of at most ``budget``
    floats and 2048 rows in memory); each block's best pair is then measured exactly from its difference.

    Shape: points (N, 3) → float
    """
    points = np.asarray(points, dtype=np.float64)
    centred = points - points.mean(0)  # better conditioned squared distances
    sq = np.einsum("ij,ij->i", centred, centred)
    rows = max(1, min(2048, budget // max(len(points), 1)))
    best = 0.0
    for s in range(0, len(points), rows):
        d2 = centred[s:s + rows] @ (-2.0 * centred[s:].T)
        d2 += sq[None, s:]  # + sq of the block's rows is added below, once per row
        j = d2.argmax(1)
        i = int((d2[np.arange(len(d2)), j] + sq[s:s + rows]).argmax())
        best = max(best, float(np.linalg.norm(points[s + i] - points[s + j[i]])))
    return best


def _check_geometry(mesh: trimesh.Trimesh, where: str) -> None:
    """One-line ValueErrors, naming ``where``, for non-finite vertices and flat (zero-thickness) meshes."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    bad = ~np.isfinite(vertices).all(1)
    if bad.any():
        raise ValueError(f"{where}: {int(bad.sum())} of {len(vertices)} vertices are not finite (NaN/inf); "
                         "expected finite coordinates — repair or re-export the mesh")
    centred = vertices - vertices.mean(0)
    thinnest = np.linalg.svd(centred, full_matrices=False)[2][-1]  # the least-spread principal direction
    thickness, extent = float(np.ptp(centred @ thinnest)), float(np.ptp(vertices, axis=0).max())
    if thickness <= 1e-6 * extent:
        raise ValueError(f"{where}: mesh is flat (zero thickness: all vertices lie in one plane); expected a "
                         f"3D surface of the object with some depth (extent {extent:.3g} m)")


def _texture_image(visual) -> Image.Image | None:
    material = getattr(visual, "material", None)
    if material is None:
        return None
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    return image


def _has_colour(mesh: trimesh.Trimesh) -> bool:
    """True when the mesh carries a texture image or non-uniform vertex/face colours."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        return _texture_image(visual) is not None and visual.uv is not None
    if visual.kind in ("vertex", "face"):
        colours = visual.vertex_colors if visual.kind == "vertex" else visual.face_colors
        return bool(np.ptp(colours[:, :3], axis=0).max() > 0)
    return False


def _uniform_visual(mesh: trimesh.Trimesh, color) -> None:
    rgba = np.array([*(np.clip(np.asarray(list(color), dtype=np.float64), 0, 1) * 255), 255], dtype=np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))


def _digest(mesh: trimesh.Trimesh, scale: float, origin_offset: np.ndarray | None = None) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        if visual.uv is not None:
            h.update(np.ascontiguousarray(visual.uv, dtype=np.float64).tobytes())
        image = _texture_image(visual)
        if image is not None:
            h.update(np.asarray(image).tobytes())
    elif visual.kind is not None:
        h.update(np.ascontiguousarray(visual.vertex_colors).tobytes())
    h.update(repr(float(scale)).encode())
    if origin_offset is not None and np.any(origin_offset):  # recentred: keys differ even for equal vertices
        h.update(b"origin_offset" + np.asarray(origin_offset, dtype=np.float64).tobytes())
    return h.hexdigest()


def _missing_obj_textures(path: Path) -> list[Path]:
    """Material libraries and ``map_Kd`` images an .obj names but that do not exist."""
    missing = []
    for line in path.read_text(errors="replace").splitlines():
        if not line.startswith("mtllib"):
            continue
        mtl = path.parent / line.split(maxsplit=1)[1].strip()
        if not mtl.is_file():
            missing.append(mtl)
            continue
        for mline in mtl.read_text(errors="replace").splitlines():
            match = re.match(r"\s*map_Kd\s+(.+)", mline)
            if match:
                image = mtl.parent / match.group(1).split()[-1]
                if not image.is_file():
                    missing.append(image)
    return missing


@dataclass
class ObjectModel:
    """A rigid object: render mesh plus metric metadata.

    Args:
        name: object name.
        mesh: render mesh in metres with TextureVisuals or vertex colours.
        points: surface points sampled for the metrics (ADD/ADD-S).
        diameter: largest distance between two mesh points (metres).
        bbox: ``(min, max)`` corners of the axis-aligned bounding box (metres).
        textured: whether the appearance carries texture (selects the textured AE loss).
        symmetry: symmetry metadata.
        digest: sha1 of vertices, faces, uv, texture/colours, scale and origin offset; a provenance key for
            caches.
        origin_offset: where the model origin lies in the mesh file's frame (metres): the bounding-box
            centre for a recentred mesh, zeros otherwise; model-frame points are ``x_mesh − origin_offset``.

    Shape: points (P, 3) float32; bbox ((3,), (3,)); origin_offset (3,) float64
    """

    name: str
    mesh: trimesh.Trimesh
    points: np.ndarray
    diameter: float
    bbox: tuple[np.ndarray, np.ndarray]
    textured: bool
    symmetry: Symmetry
    digest: str
    origin_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        name: str,
        textured: bool | None = None,
        symmetry: Symmetry | None = None,
        n_points: int = 2000,
        seed: int = 0,
        scale: float = 1.0,
        origin_offset: np.ndarray | None = None,
    ) -> "ObjectModel":
        """Wrap a metre-unit mesh, computing points, diameter, bbox and digest.

        ``textured`` defaults to whether the mesh carries a texture image or non-uniform colours;
        ``origin_offset`` (zeros by default) records where the mesh's origin lies in its file's frame.
        """
        if len(mesh.faces) == 0:
            raise ValueError(f"object {name!r}: mesh has no faces")
        _check_geometry(mesh, f"object {name!r}")
        points, _ = trimesh.sample.sample_surface(mesh, n_points, seed=np.random.default_rng(seed))
        hull = mesh.convex_hull.vertices
        offset = np.zeros(3) if origin_offset is None else np.asarray(origin_offset, dtype=np.float64).copy()
        return cls(
            name=name,
            mesh=mesh,
            points=np.asarray(points, dtype=np.float32),
            diameter=_max_distance(hull),
            bbox=(mesh.bounds[0].copy(), mesh.bounds[1].copy()),
            textured=_has_colour(mesh) if textured is None else bool(textured),
            symmetry=symmetry if symmetry is not None else Symmetry(),
            digest=_digest(mesh, scale, offset),
            origin_offset=offset,
        )

    @classmethod
    def load(
        cls,
        path: str | Path,
        name: str | None = None,
        scale: float = 1.0,
        missing_texture: str = "error",
        uniform_color=(0.7, 0.7, 0.7),
        symmetry: Symmetry | None = None,
        textured: bool | None = None,
        n_points: int = 2000,
        seed: int = 0,
        recentre: bool = False,
    ) -> "ObjectModel":
        """Load an .obj/.ply/.glb mesh (scene geometry merged) and scale it to metres.

        Args:
            path: mesh file.
            name: object name (default: the parent folder name for ``textured*.obj`` files, else the stem).
            scale: factor applied to the vertices (0.001 for millimetre meshes); must be > 0.
            missing_texture: ``'error'`` raises :class:`MissingTextureError` when an .obj's material names a
                texture that does not exist; ``'uniform'`` warns and paints the mesh ``uniform_color``.
            uniform_color: RGB in [0, 1] for the uniform fallback and for meshes without any colour.
            symmetry: symmetry metadata, in the mesh file's frame (moved with the mesh when ``recentre``).
            textured: overrides the detected textured flag.
            n_points, seed: metric surface points and the seed of their sampling.
            recentre: translate the mesh so its bounding-box centre is the origin; the model records that
                centre (in the file's frame) as ``origin_offset``, and points, bbox, diameter and digest are
                those of the recentred mesh.

        Warnings (one line each): an extent above 1 m or below 5 mm after ``scale`` (a unit mistake?); without
        ``recentre``, an origin farther than 0.1 × diameter from the bounding-box centre (every codebook view
        would sit off-centre in its RoI).

        Raises:
            FileNotFoundError, MissingTextureError, ValueError (unsupported type, ``scale`` <= 0, non-finite
            vertices, a flat mesh, extent > 3 m, a bad ``missing_texture`` / ``uniform_color``).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"mesh file not found: {path}")
        if path.suffix.lower() not in (".obj", ".ply", ".glb", ".gltf"):
            raise ValueError(f"{path}: unsupported mesh type {path.suffix!r}; expected .obj, .ply or .glb")
        uniform_color = _check_options(missing_texture, uniform_color)
        scale = float(scale)
        if not scale > 0:
            raise ValueError(f"{path}: scale must be > 0, got {scale} (a negative scale mirrors the mesh, 0 "
                             "collapses it; 0.001 converts millimetres to metres)")
        if name is None:
            name = path.parent.name if path.stem.startswith("textured") else path.stem
        missing = _missing_obj_textures(path) if path.suffix.lower() == ".obj" else []
        if missing and missing_texture == "error":
            raise MissingTextureError(
                f"{path}: texture file {missing[0].name} is missing ({missing[0]}); "
                "set `missing_texture: uniform` to render it in a uniform colour"
            )
        try:
            raw = trimesh.load(path, force="mesh", process=False, skip_materials=True)
        except Exception as e:  # trimesh raises many kinds on a broken file (a Git LFS pointer, a truncated download)
            raise ValueError(f"{path}: cannot read this mesh ({type(e).__name__}: {e}); expected a valid "
                             f"{path.suffix} file") from None
        if not len(getattr(raw, "vertices", ())):
            raise ValueError(f"{path}: no vertices; expected a triangle mesh (is the file empty or truncated?)")
        if isinstance(raw, trimesh.Trimesh):
            _check_geometry(raw, str(path))  # processing would drop non-finite vertices and their faces silently
        mesh = trimesh.load(path, force="mesh")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{path}: no triangle mesh found")
        mesh.apply_scale(scale)
        extent = float(mesh.extents.max())
        if extent > _MAX_EXTENT_M:
            raise ValueError(
                f"{path}: mesh extent is {extent:.1f} m after scale {scale}, too large for a tracked object; set "
                f"`scale` to the file's unit: {scale * 0.01:g} if it is in centimetres ({100 * extent * 0.01:.1f} cm "
                f"across), {scale * 0.001:g} if in millimetres ({100 * extent * 0.001:.1f} cm across)"
            )
        if extent > _LARGE_EXTENT_M:
            log.warning("%s: mesh extent is %.2f m after scale %s, large for a tracked object; if the file is not "
                        "in metres set `scale` (0.01 for centimetres, 0.001 for millimetres)", path, extent, scale)
        elif extent < _SMALL_EXTENT_M:
            log.warning("%s: mesh extent is %.2f mm after scale %s, small for a tracked object; if the file is "
                        "already in metres set `scale: 1.0`", path, extent * 1000, scale)
        if missing:
            log.warning("%s: texture %s is missing; rendering a uniform colour %s", path, missing[0].name,
                        uniform_color)
            _uniform_visual(mesh, uniform_color)
        elif not isinstance(mesh.visual, trimesh.visual.TextureVisuals) and mesh.visual.kind is None:
            _uniform_visual(mesh, uniform_color)  # no colour at all (e.g. a plain .ply)
        centre = mesh.bounds.mean(0)
        if recentre:
            mesh.apply_translation(-centre)
            symmetry = None if symmetry is None else symmetry.shifted(centre)
        model = cls.from_mesh(mesh, name, textured, symmetry, n_points, seed, scale, centre if recentre else None)
        if not recentre and np.linalg.norm(centre) > _ORIGIN_REFUSE_SHARE * model.diameter:
            raise FarOriginError(f"{path}: mesh origin lies {100 * np.linalg.norm(centre):.1f} cm from its bounding-box "
                             f"centre, more than its {100 * model.diameter:.1f} cm diameter: the codebook views, "
                             "centred on the origin, would miss the object; set `object.recentre=true` (poses stay "
                             "in the mesh's frame)")
        if not recentre and np.linalg.norm(centre) > _ORIGIN_WARN_SHARE * model.diameter:
            log.warning("%s: mesh origin lies %.1f cm from its bounding-box centre (%.0f%% of the %.1f cm "
                        "diameter), so every codebook view sits off-centre in its RoI; set `object.recentre=true` "
                        "to move the origin to the box centre", path, 100 * np.linalg.norm(centre),
                        100 * np.linalg.norm(centre) / model.diameter, 100 * model.diameter)
        return model


def _atlas_uv(mesh: trimesh.Trimesh, part: np.ndarray, n_parts: int, margin: float = 0.08) -> np.ndarray:
    """Per-corner UVs of an unmerged mesh: each face maps into tile (direction, part) of a 6 × n_parts atlas.

    The direction is the dominant axis and sign of the face normal; inside the tile the face is projected
    on the two other axes, normalised to the part's bounding box.
    """
    normals = mesh.face_normals
    axis = np.abs(normals).argmax(1)
    direction = 2 * axis + (normals[np.arange(len(axis)), axis] < 0)
    uv = np.zeros((len(mesh.vertices), 2))
    corners = mesh.faces
    for p in range(n_parts):
        faces = np.flatnonzero(part == p)
        verts = mesh.vertices[corners[faces]]  # (F, 3, 3)
        lo, hi = verts.reshape(-1, 3).min(0), verts.reshape(-1, 3).max(0)
        rel = (verts - lo) / np.maximum(hi - lo, 1e-9)
        other = np.array([[1, 2], [0, 2], [0, 1]])[axis[faces]]  # (F, 2)
        ab = np.take_along_axis(rel, other[:, None, :].repeat(3, 1), axis=2)  # (F, 3, 2)
        ab = margin + (1 - 2 * margin) * ab
        col = direction[faces][:, None, None]
        uv[corners[faces]] = np.concatenate(((col + ab[..., :1]) / 6, (p + ab[..., 1:]) / n_parts), axis=-1)
    return uv


def _atlas_image(colours: np.ndarray, tile: int = 128, checks=None) -> Image.Image:
    """A 6 × n_parts atlas; tile (d, p) is a two-tone checker of ``colours[p, d]`` (RGB in [0, 1])."""
    n_parts = colours.shape[0]
    image = np.zeros((n_parts * tile, 6 * tile, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:tile, 0:tile]
    for p in range(n_parts):
        for d in range(6):
            n = 2 + (p + d) % 3 if checks is None else checks
            checker = ((xx * n // tile + yy * n // tile) % 2).astype(bool)
            base = colours[p, d]
            tone = np.where(checker[..., None], base, 0.45 * base + 0.1)
            # Image rows run top-down while v runs bottom-up: part p occupies rows from the bottom.
            r0 = (n_parts - 1 - p) * tile
            image[r0:r0 + tile, d * tile:(d + 1) * tile] = (tone * 255).astype(np.uint8)
    return Image.fromarray(image)


def _textured_union(parts: list[trimesh.Trimesh], colours: np.ndarray, checks=None) -> trimesh.Trimesh:
    part_ids = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(parts)])
    mesh = trimesh.util.concatenate(parts)
    mesh.unmerge_vertices()
    uv = _atlas_uv(mesh, part_ids, len(parts))
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=_atlas_image(colours, checks=checks))
    return mesh


def _translated(mesh: trimesh.Trimesh, xyz) -> trimesh.Trimesh:
    mesh.apply_translation(xyz)
    return mesh


def default_object(n_points: int = 2000, seed: int = 0) -> ObjectModel:
    """The embedded demo object: a textured, clearly asymmetric "toy" built in code (no file).

    A 10 × 6 × 4 cm box body, an off-centre cylinder standing on it, a cone pointing out of one side and a
    small sphere on one corner; every (part, face direction) has its own colour and checker pattern, so
    every view is distinguishable. Origin at the surface centroid; diameter ≈ 0.13 m. Deterministic.
    """
    body = trimesh.creation.box(extents=(0.10, 0.06, 0.04))
    cylinder = _translated(trimesh.creation.cylinder(radius=0.016, height=0.06, sections=32), (0.028, 0.012, 0.04))
    cone = trimesh.creation.cone(radius=0.014, height=0.04, sections=32)
    cone.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    cone = _translated(cone, (-0.02, -0.028, 0.0))
    sphere = _translated(trimesh.creation.icosphere(subdivisions=2, radius=0.014), (-0.05, 0.03, -0.02))
    parts = [body, cylinder, cone, sphere]
    hues = (np.arange(6 * len(parts)) * 7 % 24) / 24.0
    colours = np.array([colorsys.hsv_to_rgb(h, 0.8, 0.95) for h in hues]).reshape(len(parts), 6, 3)
    mesh = _textured_union(parts, colours)
    mesh.apply_translation(-mesh.centroid)
    return ObjectModel.from_mesh(mesh, "default", textured=True, n_points=n_points, seed=seed)


def distractor_objects(rng: np.random.Generator, n: int, n_points: int = 200) -> list[ObjectModel]:
    """Random procedural occluders for AE training: boxes, cylinders, spheres and capsules of 3–8 cm.

    Half of them (at random) carry a random checker texture, the others random per-vertex colours.
    """
    models = []
    for i in range(n):
        kind = rng.choice(["box", "cylinder", "sphere", "capsule"])
        if kind == "box":
            mesh = trimesh.creation.box(extents=rng.uniform(0.03, 0.08, 3))
        elif kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=rng.uniform(0.015, 0.04), height=rng.uniform(0.03, 0.08))
        elif kind == "sphere":
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.015, 0.04))
        else:
            radius = rng.uniform(0.01, 0.015)
            mesh = trimesh.creation.capsule(height=rng.uniform(0.03, 0.08) - 2 * radius, radius=radius)
        if rng.random() < 0.5:
            mesh = _textured_union([mesh], rng.uniform(0.05, 1.0, (1, 6, 3)), checks=int(rng.integers(1, 6)))
        else:
            base = rng.uniform(0.05, 1.0, 3)
            noise = rng.uniform(-0.15, 0.15, (len(mesh.vertices), 3))
            rgb = np.clip(base + noise, 0, 1) * 255
            rgba = np.concatenate((rgb, np.full((len(rgb), 1), 255)), 1).astype(np.uint8)
            mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
        models.append(ObjectModel.from_mesh(mesh, f"distractor_{i}_{kind}", n_points=n_points,
                                            seed=int(rng.integers(2**31))))
    return models


def resolve_path(path: str | Path) -> Path:
    """A relative path as given if it exists from the working directory, else relative to the repo root."""
    path = Path(path)
    if path.is_absolute() or path.exists():
        return path
    return REPO_ROOT / path


def read_object_config(path: str | Path) -> dict:
    """An object config file (``conf/object/*.yaml``, or JSON) as the mapping :func:`load_object` takes.

    Raises:
        FileNotFoundError / ValueError: in one line, naming the file: missing, not YAML / JSON, not a mapping,
        or holding a Hydra interpolation (``${...}``, e.g. ``conf/object/bop.yaml``: compose it with Hydra).
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing {path}: expected an object config (conf/object/<name>.yaml)")
    try:
        spec = yaml.safe_load(path.read_text())  # JSON is YAML
    except yaml.YAMLError as err:
        raise ValueError(f"{path} is not valid YAML / JSON ({str(err).splitlines()[0]})") from None
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: expected a mapping of object keys {sorted(_SPEC_KEYS)}, got {type(spec).__name__}")
    if "_target_" in spec or any(isinstance(v, str) and "${" in v for v in spec.values()):
        raise ValueError(f"{path} is a Hydra config (it has ${{...}} or _target_): use it through trainers.* "
                         "(object=<name>), or pass the object's keys as a mapping")
    return spec


def load_object(spec: Mapping) -> ObjectModel:
    """Build an :class:`ObjectModel` from a config mapping (``conf/object/*.yaml``).

    Keys (all optional except ``name``): ``name``; ``path`` (mesh file, relative paths resolved against
    the working directory, then the repo root; null → :func:`default_object`); ``scale`` (to metres);
    ``missing_texture`` (``error``/``uniform``); ``uniform_color`` (RGB in [0, 1]); ``symmetry`` (see
    :meth:`Symmetry.from_spec`; centres in the mesh file's frame); ``textured`` (null → detected from the
    mesh; selects the AE loss); ``recentre`` (bool, default false: move the mesh origin to its bounding-box
    centre and record the shift as ``origin_offset``; the dataset readers and the BOP results writer of
    ``trainers.track`` then convert poses between the file's frame and the model's).

    Raises:
        ValueError: an unknown or malformed key (the one-line message names it), or what
        :meth:`ObjectModel.load` raises.
    """
    unknown = set(spec.keys()) - _SPEC_KEYS
    if unknown:
        raise ValueError(f"object config: unknown keys {sorted(unknown)}; expected a subset of {sorted(_SPEC_KEYS)}")
    if "name" not in spec:
        raise ValueError("object config: missing key 'name'")
    missing_texture = spec.get("missing_texture", "error")
    uniform_color = _check_options(missing_texture, spec.get("uniform_color", (0.7, 0.7, 0.7)))
    try:
        scale = float(spec.get("scale", 1.0))
    except (TypeError, ValueError):
        raise ValueError(f"object config: scale must be a number > 0 (0.001 for millimetres), "
                         f"got {spec.get('scale')!r}") from None
    recentre = spec.get("recentre", False)
    if not isinstance(recentre, bool):
        raise ValueError(f"object config: recentre must be true or false, got {recentre!r}")
    symmetry = Symmetry.from_spec(spec.get("symmetry"))
    textured = spec.get("textured")
    if spec.get("path") is None:
        if recentre:
            raise ValueError("object config: recentre applies to a mesh file (path); the built-in object "
                             "(path: null) keeps its origin at its surface centroid")
        if scale != 1.0:
            raise ValueError(f"object config: scale applies to a mesh file (path); the built-in object (path: null) "
                             f"is in metres already, got scale={spec.get('scale')!r}")
        model = default_object()
        model.name = str(spec["name"])
        model.symmetry = symmetry
        if textured is not None:
            model.textured = bool(textured)
        return model
    return ObjectModel.load(
        resolve_path(spec["path"]),
        name=str(spec["name"]),
        scale=scale,
        missing_texture=missing_texture,
        uniform_color=uniform_color,
        symmetry=symmetry,
        textured=textured,
        recentre=recentre,
    )
