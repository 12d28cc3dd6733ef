"""Rotations: the Euler grid of the rotation distribution, conversions, geodesic angle, Markley average,
allocentric ↔ egocentric correction.

Convention:
    A grid rotation with azimuth ``a``, elevation ``e`` and in-plane angle ``g`` is the object-to-camera
    rotation ``R = Rz(g) · Rx(e) · Ry(a)`` in the OpenCV camera frame: the object first spins by ``a`` about
    the camera's vertical (y, down) axis, then tilts by ``e`` about the camera's x axis, then rotates by ``g``
    in the image plane about the optical axis. ``a, g ∈ [0, 2π)``, ``e ∈ [-π/2, π/2]`` — Tait–Bryan angles
    whose middle angle spans a half circle cover SO(3). They satisfy the identity
    ``(a, e, g) ≡ (a + π, π − e, g + π)``, which is how a blur steps over the elevation ends.
    Quaternions are (w, x, y, z). Angles are radians.
"""

from __future__ import annotations

import math
from functools import cached_property

import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from torch import Tensor

__all__ = [
    "EulerGrid",
    "euler_to_matrix",
    "matrix_to_euler",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "geodesic_angle",
    "quaternion_angle",
    "markley_average",
    "ray_rotation",
    "allocentric_to_egocentric",
    "egocentric_to_allocentric",
    "random_rotations",
]


def _axis_rotation(angle: Tensor, axis: int) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = (one, zero, zero, zero, c, -s, zero, s, c)
    elif axis == 1:
        rows = (c, zero, s, zero, one, zero, -s, zero, c)
    else:
        rows = (c, -s, zero, s, c, zero, zero, zero, one)
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def euler_to_matrix(angles: Tensor) -> Tensor:
    """Grid Euler angles (azimuth, elevation, in-plane) → rotation ``Rz(g) Rx(e) Ry(a)``.

    Shape: angles (..., 3) radians → (..., 3, 3)
    """
    a, e, g = angles.unbind(-1)
    return _axis_rotation(g, 2) @ _axis_rotation(e, 0) @ _axis_rotation(a, 1)


def matrix_to_euler(R: Tensor) -> Tensor:
    """Inverse of :func:`euler_to_matrix`, with ``a, g ∈ [0, 2π)`` and ``e ∈ [-π/2, π/2]``.

    At the poles (|e| = π/2) azimuth and in-plane angle are coupled; the azimuth is then set to 0.

    Shape: R (..., 3, 3) → (..., 3)
    """
    e = torch.asin(R[..., 2, 1].clamp(-1.0, 1.0))
    cos_e = torch.cos(e)
    regular = cos_e > 1e-6
    a = torch.where(regular, torch.atan2(-R[..., 2, 0], R[..., 2, 2]), torch.zeros_like(e))
    g_regular = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    g_pole = torch.atan2(R[..., 1, 0], R[..., 0, 0])  # with a = 0, R = Rz(g) Rx(±π/2)
    g = torch.where(regular, g_regular, g_pole)
    two_pi = 2.0 * math.pi
    return torch.stack((torch.remainder(a, two_pi), e, torch.remainder(g, two_pi)), dim=-1)


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """Rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0.

    Shape: (..., 3, 3) → (..., 4)
    """
    q = rotation_matrix_to_quaternion(R.contiguous())
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Quaternion (w, x, y, z), not necessarily unit → rotation matrix.

    Shape: (..., 4) → (..., 3, 3)
    """
    return quaternion_to_rotation_matrix(q / q.norm(dim=-1, keepdim=True))


def geodesic_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Angle of the relative rotation ``R1ᵀ R2`` in ``[0, π]``, computed stably with atan2.

    Shape: R1, R2 broadcastable (..., 3, 3) → (...)
    """
    Rd = R1.transpose(-1, -2) @ R2
    trace = Rd[..., 0, 0] + Rd[..., 1, 1] + Rd[..., 2, 2]
    skew = torch.stack((Rd[..., 2, 1] - Rd[..., 1, 2], Rd[..., 0, 2] - Rd[..., 2, 0], Rd[..., 1, 0] - Rd[..., 0, 1]), -1)
    return torch.atan2(skew.norm(dim=-1), trace - 1.0)


def quaternion_angle(q1: Tensor, q2: Tensor) -> Tensor:
    """Geodesic angle between the rotations of unit quaternions; ``q`` and ``−q`` alike.

    Shape: q1, q2 broadcastable (..., 4) → (...)
    """
    dot = (q1 * q2).sum(-1).abs().clamp(max=1.0)
    return 2.0 * torch.acos(dot)


def markley_average(q: Tensor, weights: Tensor | None = None, reference: Tensor | None = None) -> Tensor:
    """Weighted quaternion average of Markley et al. (2007): the unit eigenvector of the largest eigenvalue
    of ``Σ wᵢ qᵢ qᵢᵀ``. Insensitive to the signs of the inputs.

    Args:
        q: unit quaternions (w, x, y, z).
        weights: non-negative weights (uniform when None).
        reference: the sign of the result is chosen to agree with this quaternion (else w ≥ 0).

    Shape: q (N, 4), weights (N,), reference (4,) → (4,)
    """
    if q.ndim != 2 or q.shape[-1] != 4 or q.shape[0] == 0:
        raise ValueError(f"markley_average expects quaternions of shape (N>0, 4), got {tuple(q.shape)}")
    w = torch.ones(q.shape[0], dtype=q.dtype, device=q.device) if weights is None else weights.to(q.dtype)
    M = (q * w[:, None]).T @ q
    _, vecs = torch.linalg.eigh(M.double())
    mean = vecs[:, -1].to(q.dtype)
    ref = reference if reference is not None else torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=q.dtype, device=q.device)
    return -mean if (mean * ref).sum() < 0 else mean


def ray_rotation(t: Tensor) -> Tensor:
    """The minimal rotation taking the optical axis (0, 0, 1) onto the viewing ray ``t / |t|``.

    Shape: t (..., 3) → (..., 3, 3)
    """
    d = t / t.norm(dim=-1, keepdim=True)
    z = torch.zeros_like(d)
    z[..., 2] = 1.0
    axis = torch.cross(z, d, dim=-1)
    s = axis.norm(dim=-1, keepdim=True)
    c = d[..., 2:3]
    k = torch.where(s > 1e-12, axis / s.clamp_min(1e-12), torch.zeros_like(axis))
    K = torch.zeros(*d.shape[:-1], 3, 3, dtype=d.dtype, device=d.device)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - K.transpose(-1, -2)
    eye = torch.eye(3, dtype=d.dtype, device=d.device).expand_as(K)
    return eye + s[..., None] * K + (1.0 - c[..., None]) * (K @ K)


def allocentric_to_egocentric(R_allo: Tensor, t: Tensor) -> Tensor:
    """Rotation seen in a RoI centred on ``t`` (allocentric: as if on the optical axis, which is how the
    codebook is rendered) → object-to-camera rotation: ``R_ego = ray_rotation(t) · R_allo``.

    Shape: R_allo (..., 3, 3), t (..., 3) → (..., 3, 3)
    """
    return ray_rotation(t) @ R_allo


def egocentric_to_allocentric(R_ego: Tensor, t: Tensor) -> Tensor:
    """Inverse of :func:`allocentric_to_egocentric`: ``R_allo = ray_rotation(t)ᵀ · R_ego``.

    Shape: R_ego (..., 3, 3), t (..., 3) → (..., 3, 3)
    """
    return ray_rotation(t).transpose(-1, -2) @ R_ego


def random_rotations(n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """``n`` rotations drawn uniformly on SO(3) (normalised Gaussian quaternions).

    Shape: → (n, 3, 3)
    """
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return quaternion_to_matrix(q).to(dtype)


class EulerGrid:
    """The discretisation of SO(3) over which each particle carries its rotation distribution.

    Bins are ordered azimuth-major: flat index ``(i_a · n_e + i_e) · n_g + i_g``, so a distribution of shape
    ``(..., M)`` views as ``(..., n_a, n_e, n_g)``. Azimuth and in-plane angle start at 0; elevation runs
    from -90° to +90° inclusive. At 5°: 72 × 37 × 72 = 191,808 bins.

    Args:
        step_deg: bin size in degrees; must divide 90.
    """

    def __init__(self, step_deg: float = 5.0) -> None:
        ratio = 90.0 / float(step_deg)
        if step_deg <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"rotation grid step_deg must divide 90 degrees, got {step_deg}")
        self.step_deg = float(step_deg)
        self.step = math.radians(step_deg)
        n_half = int(round(ratio))
        self.shape = (4 * n_half, 2 * n_half + 1, 4 * n_half)

    @property
    def size(self) -> int:
        """Number of bins M."""
        n_a, n_e, n_g = self.shape
        return n_a * n_e * n_g

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        return f"EulerGrid(step_deg={self.step_deg:g}, shape={self.shape}, size={self.size})"

    def to_dict(self) -> dict:
        """A description of the grid for provenance keys and saved files."""
        return {"kind": "euler_azimuth_elevation_inplane", "step_deg": self.step_deg, "shape": list(self.shape)}

    def axes(self, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor, Tensor]:
        """The azimuth, elevation and in-plane angles of the grid axes (radians)."""
        n_a, n_e, n_g = self.shape
        s = self.step
        az = torch.arange(n_a, dtype=dtype) * s
        el = torch.arange(n_e, dtype=dtype) * s - math.pi / 2
        ip = torch.arange(n_g, dtype=dtype) * s
        return az, el, ip

    def angles(self, index: Tensor | None = None) -> Tensor:
        """Euler angles (azimuth, elevation, in-plane) of bins (all when ``index`` is None).

        Shape: index (...) int64 → (..., 3) float64
        """
        az, el, ip = self.axes()
        if index is None:
            index = torch.arange(self.size)
        ia, ie, ig = self.unravel(index)
        return torch.stack((az[ia], el[ie], ip[ig]), dim=-1)

    def unravel(self, index: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Flat bin index → (azimuth, elevation, in-plane) indices."""
        _, n_e, n_g = self.shape
        return index // (n_e * n_g), (index // n_g) % n_e, index % n_g

    def ravel(self, ia: Tensor, ie: Tensor, ig: Tensor) -> Tensor:
        """(azimuth, elevation, in-plane) indices → flat index; azimuth and in-plane wrap around."""
        n_a, n_e, n_g = self.shape
        return ((ia % n_a) * n_e + ie) * n_g + (ig % n_g)

    @cached_property
    def _matrices64(self) -> Tensor:
        return euler_to_matrix(self.angles())

    @cached_property
    def _quaternions64(self) -> Tensor:
        return matrix_to_quaternion(self._matrices64)

    def matrices(self, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
        """Rotation matrices of all bins (one copy per dtype and device, made once). Shape: → (M, 3, 3)"""
        return self._table("matrices", self._matrices64, dtype, device)

    def quaternions(self, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
        """Unit quaternions (w ≥ 0) of all bins (one copy per dtype and device, made once). Shape: → (M, 4)"""
        return self._table("quaternions", self._quaternions64, dtype, device)

    def _table(self, name: str, table: Tensor, dtype: torch.dtype, device) -> Tensor:
        """``table`` in ``dtype`` on ``device``, cached: the per-frame lookups (:meth:`nearest`) convert nothing.
        The copies are shared: callers must not write into them."""
        dev = torch.device("cpu") if device is None else torch.device(device)
        if dev.type == "cuda" and dev.index is None:  # "cuda" and "cuda:<current>" are one device: one copy
            dev = torch.device("cuda", torch.cuda.current_device())
        key = (name, dtype, dev)
        cache = self.__dict__.setdefault("_tables", {})
        if key not in cache:
            cache[key] = table.to(dtype=dtype, device=key[2])
        return cache[key]

    def nearest(self, R: Tensor, chunk: int = 256) -> tuple[Tensor, Tensor]:
        """The grid bin nearest (geodesically) to each rotation, and the angle to it.

        Shape: R (K, 3, 3) → index (K,) int64, angle (K,) radians
        """
        grid_q = self.quaternions(torch.float32, R.device)
        q = matrix_to_quaternion(R.reshape(-1, 3, 3).to(torch.float32))
        best, idx = [], []
        for part in q.split(chunk):
            dots = (part @ grid_q.T).abs()
            value, index = dots.max(dim=-1)
            best.append(value)
            idx.append(index)
        index = torch.cat(idx)
        angle = geodesic_angle(self.matrices(torch.float64, R.device)[index], R.reshape(-1, 3, 3).double())
        return index, angle
