"""Pictures a researcher reads: tracking overlays, rotation-distribution plots, AUC and coverage curves, GIFs.

Convention:
    Images are (H, W, 3) uint8 RGB; boxes (x0, y0, x1, y1) in continuous pixel coordinates (rbpf.camera);
    distances in metres, angles in degrees only on plot axes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

__all__ = [
    "draw_boxes",
    "blend_render",
    "tracking_overlay",
    "write_animation",
    "VideoStream",
    "accuracy_curve",
    "plot_auc_curves",
    "plot_coverage_curves",
    "plot_rotation_distribution",
]

RED, GREEN, BLUE = (255, 0, 0), (0, 200, 0), (40, 120, 255)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path, dpi: int = 120) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    _pyplot().close(fig)
    return path


def draw_boxes(image: np.ndarray, boxes, color=GREEN, thickness: int = 1) -> np.ndarray:
    """A copy of ``image`` with ``boxes`` drawn as rectangles (edges rounded to the nearest pixel).

    Shape: image (H, W, 3) uint8, boxes (K, 4) → (H, W, 3) uint8
    """
    out = np.ascontiguousarray(image.copy())
    for x0, y0, x1, y1 in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        cv2.rectangle(out, (int(round(x0 + 0.5)), int(round(y0 + 0.5))), (int(round(x1 - 0.5)), int(round(y1 - 0.5))),
                      color, thickness, lineType=cv2.LINE_8)
    return out


def blend_render(image: np.ndarray, color: np.ndarray, depth: np.ndarray, alpha: float = 0.6,
                 outline=BLUE) -> np.ndarray:
    """Superimpose a render (e.g. the object model at the estimated pose) on an image, with its outline.

    Shape: image, color (H, W, 3) uint8; depth (H, W) metres, 0 = empty → (H, W, 3) uint8
    """
    mask = depth > 0
    out = image.astype(np.float32)
    out[mask] = (1 - alpha) * out[mask] + alpha * color[mask].astype(np.float32)
    out = out.clip(0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, outline, 1, lineType=cv2.LINE_8)
    return out


def tracking_overlay(image: np.ndarray, gt_box=None, particle_boxes=None, render=None, text: str | None = None,
                     max_particle_boxes: int = 50) -> np.ndarray:
    """The paper's qualitative figure: ground-truth box red, particle RoIs green, the object model drawn at
    the estimate (``render = (color, depth)`` rendered at the estimated pose with the frame's intrinsics).

    Shape: image (H, W, 3) uint8 → (H, W, 3) uint8
    """
    out = image
    if render is not None:
        out = blend_render(out, *render)
    if particle_boxes is not None:
        boxes = np.asarray(particle_boxes).reshape(-1, 4)
        step = max(1, len(boxes) // max_particle_boxes)
        out = draw_boxes(out, boxes[::step], GREEN, 1)
    if gt_box is not None:
        out = draw_boxes(out, gt_box, RED, 2)
    if text:
        out = np.ascontiguousarray(out.copy())
        cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return out


class VideoStream:
    """An MP4 written frame by frame (OpenCV ``VideoWriter``, ``mp4v``): nothing is held in memory. The file
    appears under its name only when :meth:`close` finishes it (written as ``.<name>.partial.mp4`` before).

    Shape: write (H, W, 3) uint8 RGB, every frame the size of the first
    """

    def __init__(self, path: str | Path, fps: float = 10.0) -> None:
        self.path, self.fps = Path(path), float(fps)
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"VideoStream writes .mp4 files, got {self.path}")
        self.partial = self.path.with_name(f".{self.path.stem}.partial.mp4")
        self.writer, self.size, self.frames = None, None, 0

    def write(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(str(self.partial), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self.writer.isOpened():
                raise RuntimeError(f"OpenCV cannot write MP4 video to {self.partial} (no mp4v encoder?)")
            self.size = (w, h)
        if (w, h) != self.size:
            raise ValueError(f"VideoStream {self.path}: frame is {w}x{h}, the video {self.size[0]}x{self.size[1]}")
        self.writer.write(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path | None:
        """Finish the file; returns its path (None when nothing was written)."""
        if self.writer is None:
            return None
        self.writer.release()
        self.writer = None
        os.replace(self.partial, self.path)
        return self.path


def write_animation(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0) -> Path:
    """Write frames as an animated GIF (``.gif``) or an MP4 (``.mp4``, through OpenCV).

    Shape: frames K × (H, W, 3) uint8
    """
    path = Path(path)
    if not frames:
        raise ValueError(f"write_animation: no frames to write to {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".mp4":
        h, w = frames[0].shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        writer.release()
    else:
        import imageio.v2 as imageio

        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    return path


def accuracy_curve(distances, max_threshold: float = 0.1, n: int = 201) -> tuple[np.ndarray, np.ndarray]:
    """Share of distances below each threshold in ``[0, max_threshold]`` (the curve under the YCB-Video AUC).

    Shape: distances (K,) → thresholds (n,), accuracy (n,)
    """
    d = np.asarray(distances, dtype=np.float64)
    d = np.where(np.isfinite(d), d, np.inf)
    thresholds = np.linspace(0.0, max_threshold, n)
    accuracy = (d[None, :] <= thresholds[:, None]).mean(axis=1) if d.size else np.zeros(n)
    return thresholds, accuracy


def plot_auc_curves(curves: Mapping[str, Sequence[float]], path: str | Path, metric: str = "ADD",
                    max_threshold: float = 0.1, aucs: Mapping[str, float] | None = None) -> Path:
    """Accuracy–threshold curves (one per method) for ADD or ADD-S distances, as in the YCB-Video papers."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, distances in curves.items():
        x, y = accuracy_curve(distances, max_threshold)
        label = f"{name} (AUC {aucs[name]:.1f})" if aucs and name in aucs else name
        ax.plot(100 * x, y, label=label)
    ax.set_xlabel(f"{metric} threshold (cm)")
    ax.set_ylabel("accuracy")
    ax.set_xlim(0, 100 * max_threshold)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_coverage_curves(curves: Mapping[str, tuple[Sequence[float], Sequence[float]]], path: str | Path,
                         title: str = "rotation coverage") -> Path:
    """Rotation-coverage-percentile curves: ``curves[name] = (percentiles, covered share)``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, (p, share) in curves.items():
        ax.plot(p, share, marker=".", label=name)
    ax.set_xscale("log")
    ax.set_xlabel("top p% of the rotation distribution")
    ax.set_ylabel("share of frames with ground truth covered")
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_rotation_distribution(probs, grid, path: str | Path, gt_angles=None, quantile: float = 0.99,
                               title: str = "rotation distribution") -> Path:
    """The paper's figure: viewpoints (azimuth, elevation; in-plane marginalised) whose probability exceeds
    a threshold drawn as radial lines on the unit sphere, length proportional to probability; beside it the
    azimuth × elevation heat map.

    Args:
        probs: a distribution over the grid bins (any non-negative weights).
        grid: the :class:`rbpf.rotations.EulerGrid` the distribution lives on.
        gt_angles: optional (azimuth, elevation) of the ground truth in radians, marked on both panels.
        quantile: viewpoints above this quantile of the viewpoint marginal are drawn.

    Shape: probs (M,)
    """
    plt = _pyplot()
    p = np.asarray(probs, dtype=np.float64).reshape(grid.shape)
    view = p.sum(axis=2)
    view = view / max(view.sum(), 1e-300)
    az, el, _ = (a.numpy() for a in grid.axes())
    A, E = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack((np.cos(E) * np.sin(A), -np.sin(E), np.cos(E) * np.cos(A)), axis=-1)
    keep = view >= np.quantile(view, quantile)
    length = 0.8 * view / max(view.max(), 1e-300)
    fig = plt.figure(figsize=(10, 4.4))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    u, v = np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12)
    ax.plot_wireframe(np.outer(np.cos(u), np.sin(v)), np.outer(np.sin(u), np.sin(v)), np.outer(np.ones_like(u), np.cos(v)),
                      color="0.85", linewidth=0.4)
    d, L = dirs[keep], length[keep]
    for (x, y, z), l in zip(d, L):
        ax.plot([x, x * (1 + l)], [y, y * (1 + l)], [z, z * (1 + l)], color="tab:red", linewidth=1)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    im = ax2.imshow(view.T, origin="lower", aspect="auto", extent=(0, 360, -90, 90), cmap="magma")
    if gt_angles is not None:
        ax2.plot(np.degrees(gt_angles[0]) % 360, np.degrees(gt_angles[1]), "c+", markersize=12, markeredgewidth=2)
    ax2.set_xlabel("azimuth (deg)")
    ax2.set_ylabel("elevation (deg)")
    fig.colorbar(im, ax=ax2, fraction=0.046)
    return _save(fig, path, dpi=110)
