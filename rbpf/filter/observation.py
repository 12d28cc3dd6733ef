"""Observation likelihoods (paper, "Observation Likelihoods" and "RGB-D Extension"): RoI crops → codes →
cosine similarities → rotation likelihoods; translation likelihood; rotation posterior; depth likelihood.

Convention:
    Boxes ``(x0, y0, x1, y1)`` in continuous pixel coordinates, pixel i centred at i (:mod:`rbpf.camera`);
    crops resample a box edge to edge onto an ``S × S`` grid (``align_corners=False``), exactly the picture
    that rendering with ``Intrinsics.crop(box, S)`` gives. Depth in metres, 0 = missing. Similarities are
    cosines in [-1, 1].
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from rbpf.camera import Intrinsics
from rbpf.precision import compute_dtype, native_bf16

__all__ = ["roi_affine", "crop_rois", "image_tensor", "rotation_likelihood", "gaussian_likelihood_",
           "translation_likelihood", "box_likelihood", "rotation_posterior", "depth_likelihood",
           "free_space_violation", "FusedEncoder",
           "MeshDepthRenderer", "LIKELIHOOD_FLOOR_LOG"]

#: the Gaussian exponent is clamped here so every likelihood stays a normal float (no underflow to 0,
#: no slow denormal exp) and every particle keeps a positive weight: φ ≥ exp(−64).
LIKELIHOOD_FLOOR_LOG = -64.0


def image_tensor(image: np.ndarray | Tensor, device=None) -> Tensor:
    """uint8 ``(H, W, C)`` (or ``(H, W)`` depth) → float ``(1, C, H, W)`` on ``device``; colour scaled to [0, 1].

    Shape: (H, W, 3) uint8 → (1, 3, H, W); (H, W) float → (1, 1, H, W)
    """
    t = torch.as_tensor(np.ascontiguousarray(image) if isinstance(image, np.ndarray) else image, device=device)
    if t.ndim == 2:
        return t.float()[None, None]
    if t.ndim != 3:
        raise ValueError(f"image must be (H, W, C) or (H, W), got shape {tuple(t.shape)}")
    scale = 1.0 / 255.0 if t.dtype == torch.uint8 else 1.0
    return (t.permute(2, 0, 1).float() * scale)[None]


def roi_affine(boxes: Tensor, width: int, height: int) -> Tensor:
    """Affine matrices (``F.affine_grid``, ``align_corners=False``) mapping an output crop onto each box.

    Output normalised x ∈ [-1, 1] (crop edges) ↦ input pixel x0 … x1 (box edges), and input pixel u sits at
    normalised ``(2u + 1) / W − 1``.

    Shape: boxes (N, 4) → (N, 2, 3)
    """
    x0, y0, x1, y1 = boxes.unbind(-1)
    theta = boxes.new_zeros(boxes.shape[0], 2, 3)
    theta[:, 0, 0] = (x1 - x0) / width
    theta[:, 0, 2] = (x0 + x1 + 1.0) / width - 1.0
    theta[:, 1, 1] = (y1 - y0) / height
    theta[:, 1, 2] = (y0 + y1 + 1.0) / height - 1.0
    return theta


def crop_rois(image: Tensor, boxes: Tensor, size: int, mode: str = "bilinear") -> Tensor:
    """Crop and resample every box of ``image`` to ``size × size`` in one ``grid_sample`` (zeros outside).

    Args:
        image: one image ``(1, C, H, W)`` (or ``(C, H, W)``).
        boxes: RoI boxes (continuous pixel coordinates, edge to edge).
        size: output side S.
        mode: ``'bilinear'`` for colour, ``'nearest'`` for depth (no mixing across depth edges).

    Shape: image (1, C, H, W), boxes (N, 4) → (N, C, S, S)
    """
    if image.ndim == 3:
        image = image[None]
    n = boxes.shape[0]
    _, c, h, w = image.shape
    theta = roi_affine(boxes.to(image), w, h)
    grid = F.affine_grid(theta, [n, c, size, size], align_corners=False)
    return F.grid_sample(image.expand(n, c, h, w), grid, mode=mode, padding_mode="zeros", align_corners=False)


def gaussian_likelihood_(z: Tensor, centre: Tensor) -> Tensor:
    """In place: ``z ← exp(−min((z − centre)², −LIKELIHOOD_FLOOR_LOG))`` for standardised similarities
    ``z = s / (σ√2)`` (so φ = exp(−(s − c)² / 2σ²)), in four passes over ``z`` (sub, clamp, −x², exp).

    Shape: z (N, M) float32, centre () → z
    """
    z.sub_(centre).clamp_(min=-(-LIKELIHOOD_FLOOR_LOG) ** 0.5)
    torch.addcmul(z.new_zeros(()), z, z, value=-1.0, out=z)
    return z.exp_()


def rotation_likelihood(similarities: Tensor, sigma: float, out: Tensor | None = None):
    """Eq. (similarity): ``P(R_c^j | Z, T^i) ∝ φ(cos_ij)``, φ a Gaussian of std ``sigma`` centred at the
    maximum similarity over all codes and all particles. Computed in place when ``out is similarities``.

    Args:
        similarities: cosine similarities to every codebook entry (float32 or bfloat16).
        sigma: std of φ (the paper uses 0.03–0.1).
        out: float32 result buffer (may be ``similarities`` itself).

    Returns:
        ``(likelihood, best, best_bin, global_max)``: likelihood ``(N, M)`` with maximum 1 and floor
        ``exp(LIKELIHOOD_FLOOR_LOG)``, per-particle maximum similarity and its bin, and the overall maximum.

    Shape: similarities (N, M) → (N, M), (N,), (N,) int64, ()
    """
    if sigma <= 0:
        raise ValueError(f"similarity sigma must be > 0, got {sigma}")
    best, best_bin = similarities.max(dim=1)
    best = best.float()
    top = best.max()
    if out is None:
        out = torch.empty(similarities.shape, dtype=torch.float32, device=similarities.device)
    k = 1.0 / (sigma * 2.0**0.5)
    torch.mul(similarities, k, out=out)
    return gaussian_likelihood_(out, top * k), best, best_bin, top


def translation_likelihood(likelihood: Tensor) -> Tensor:
    """``P(Z | T^i) = Σ_j P(R_c^j | Z, T^i)``: the sum of a particle's rotation likelihood over all bins.

    Shape: likelihood (N, M) → (N,)
    """
    return likelihood.sum(dim=1)


def box_likelihood(iou: Tensor, sigma: float) -> Tensor:
    """``φ_box = exp(−(1 − IoU)² / 2σ²)``: how well the 2D box a hypothesis projects to (a view's box at its
    translation) agrees with a detector box; not in the paper, whose initialisation scores hypotheses by
    their codebook likelihood alone (see ``FilterConfig.init_box_sigma`` and ``box_sigma``). Clamped at
    ``exp(LIKELIHOOD_FLOOR_LOG)`` like the other likelihoods, so a detector box that no particle overlaps
    leaves every weight positive (no 0 / 0) at any σ.

    Shape: iou (N,) → (N,)
    """
    if sigma <= 0:
        raise ValueError(f"box likelihood sigma must be > 0, got {sigma}")
    return torch.exp((-0.5 * ((1.0 - iou) / sigma) ** 2).clamp_min(LIKELIHOOD_FLOOR_LOG))


def rotation_posterior(likelihood: Tensor, prior: Tensor, prior_index: Tensor, out: Tensor,
                       workspace: Tensor | None = None):
    """Eq. (rotation update): ``P(R | T^i, Z_1:k) ∝ P(R | T^i, Z_k) · P(R | R_{k-1})`` per bin, and its sum
    ``Σ_R`` — the factor of the translation posterior (the particle's weight).

    Args:
        likelihood: rotation likelihoods of the N particles.
        prior: the blurred priors of the distinct distributions (normalised rows).
        prior_index: row of ``prior`` that each particle carries.
        out: result buffer ``(N, M)`` (unnormalised posterior; may be ``likelihood`` itself).
        workspace: with ``out is likelihood``: a float buffer of at least M elements that the priors are
            gathered into, as many particles at a time as it holds (else one ``(N, M)`` temporary).

    Returns:
        ``(posterior, mass)`` with ``mass = posterior.sum(1)`` (> 0: likelihoods have a positive floor).

    Shape: likelihood (N, M), prior (U, M), prior_index (N,) → (N, M), (N,)
    """
    n, m = likelihood.shape
    # torch.gather over an expanded index is one parallel loop (index_select copies row by row, which stalls
    # badly when the CPU is shared)
    if out is not likelihood:  # gather straight into the (reused) result buffer, then multiply in place
        torch.gather(prior, 0, prior_index[:, None].expand(out.shape), out=out)
        return out.mul_(likelihood), out.sum(dim=1)
    if workspace is None:
        return out.mul_(prior[prior_index]), out.sum(dim=1)
    step = workspace.numel() // m
    if step < 1:
        raise ValueError(f"rotation_posterior: the workspace holds {workspace.numel()} elements, fewer than one "
                         f"distribution ({m})")
    for a in range(0, n, step):
        b = min(a + step, n)
        gathered = workspace[: (b - a) * m].view(b - a, m)
        torch.gather(prior, 0, prior_index[a:b, None].expand(b - a, m), out=gathered)
        out[a:b].mul_(gathered)
    return out, out.sum(dim=1)


def depth_likelihood(rendered: Tensor, observed: Tensor, margin: float, tau: float, sigma: float):
    """RGB-D extension: visibility mask ``V = {p : Ẑ(p) − Z(p) < m}`` over rendered pixels, visible depth
    discrepancy ``Δ = avg_{p∈V} min(|Z(p) − Ẑ(p)| / τ, 1)``, depth score ``s = v (1 − Δ)`` with ``v`` the
    visible fraction of rendered pixels, and ``P(Z^D | T^i) = φ'(s)``, φ' a Gaussian of std ``sigma``
    centred at the best score of all particles. Missing measurements (0) count as not visible; a particle
    with nothing rendered or nothing visible scores 0.

    Returns:
        ``(likelihood, score, visibility, discrepancy)``.

    Shape: rendered (N, h, w), observed (N, h, w) metres → (N,) each
    """
    if margin <= 0 or tau <= 0 or sigma <= 0:
        raise ValueError(f"depth likelihood needs margin, tau, sigma > 0, got {margin}, {tau}, {sigma}")
    drawn = rendered > 0
    visible = drawn & (observed > 0) & (rendered - observed < margin)
    n_drawn = drawn.flatten(1).sum(1)
    n_vis = visible.flatten(1).sum(1)
    err = torch.where(visible, ((observed - rendered).abs() / tau).clamp_(max=1.0), torch.zeros_like(observed))
    discrepancy = torch.where(n_vis > 0, err.flatten(1).sum(1) / n_vis.clamp_min(1), torch.ones_like(err[:, 0, 0]))
    visibility = n_vis / n_drawn.clamp_min(1)
    score = visibility * (1.0 - discrepancy)
    d = (score - score.max()) / sigma
    likelihood = torch.exp((-0.5 * d * d).clamp_min(LIKELIHOOD_FLOOR_LOG))
    return likelihood, score, visibility, discrepancy


def free_space_violation(rendered: Tensor, observed: Tensor, tau: float) -> Tensor:
    """RGB-D failure measure (not in the paper): the share of a particle's rendered pixels that lie in front of
    the measured surface by more than ``tau``:
    ``|{p : Ẑ(p) > 0, Z(p) > 0, Ẑ(p) < Z(p) − τ}| / |{p : Ẑ(p) > 0}|``.
    The camera would see the object there, yet it sees something farther: the object is not where the particle
    puts it. An occluder only ever makes ``Z`` nearer than ``Ẑ``, so occlusion does not raise it; a pose too near
    (the wrong scale of a crop matched to a wrong view) raises it towards 1. A particle with nothing rendered
    scores 0.

    Shape: rendered (N, h, w), observed (N, h, w) metres → (N,)
    """
    if tau <= 0:
        raise ValueError(f"free-space violation needs tau > 0, got {tau}")
    drawn = rendered > 0
    front = drawn & (observed > 0) & (rendered < observed - tau)
    return front.flatten(1).sum(1).float() / drawn.flatten(1).sum(1).clamp_min(1).float()


class FusedEncoder:
    """Inference-only encoder of a :class:`rbpf.autoencoder.AutoEncoder` on CPU: oneDNN convolutions with the
    ReLU fused into each (no separate activation pass) and weights packed once, in bfloat16 (AMX) or float32.
    Same codes as ``AutoEncoder.encode`` (exactly in float32, to bf16 rounding in bfloat16).

    Args:
        encoder: the auto-encoder (its ``encoder_conv`` stack of Conv2d + ReLU and ``encoder_fc``); its
            current weights are copied, so later changes to it are not seen.
        dtype: ``torch.bfloat16`` (a CPU with native bf16 only) or ``torch.float32``; None → bf16 where native.
        batch: typical batch size (a packing hint; any batch size works).

    Shape: images (B, 3, S, S) in [0, 1] → codes (B, D) float32
    """

    def __init__(self, encoder, dtype: torch.dtype | None = None, batch: int = 100) -> None:
        if not self.supports(encoder, torch.device("cpu")):
            raise ValueError("FusedEncoder needs an AutoEncoder (Conv2d + ReLU encoder) and oneDNN on CPU")
        dtype = compute_dtype(True, "cpu") if dtype is None else dtype
        if dtype == torch.bfloat16 and not native_bf16("cpu"):
            raise ValueError("FusedEncoder: this CPU has no native bfloat16 (oneDNN needs AVX-512 or AMX); use "
                             "float32 (rbpf.precision.compute_dtype picks it)")
        self.dtype, self.size = dtype, int(encoder.input_size)
        self.layers = []
        side = self.size
        for conv in (m for m in encoder.encoder_conv if isinstance(m, torch.nn.Conv2d)):
            w = conv.weight.detach().to("cpu", dtype).contiguous(memory_format=torch.channels_last)
            packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
                w.to_mkldnn(), list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups,
                [int(batch), conv.in_channels, side, side])
            self.layers.append((packed, conv.bias.detach().to("cpu", dtype), list(conv.padding),
                                list(conv.stride), list(conv.dilation), conv.groups))
            side = (side + 2 * conv.padding[0] - conv.dilation[0] * (conv.kernel_size[0] - 1) - 1) // conv.stride[0] + 1
        fc = encoder.encoder_fc
        self.fc_weight, self.fc_bias = fc.weight.detach().to("cpu", dtype), fc.bias.detach().to("cpu", dtype)

    @staticmethod
    def supports(encoder, device) -> bool:
        """Whether ``encoder`` is a Conv2d + ReLU auto-encoder and ``device`` a CPU with oneDNN."""
        layers = list(getattr(encoder, "encoder_conv", ()))
        convs, relus = layers[0::2], layers[1::2]
        return (torch.device(device).type == "cpu" and torch.backends.mkldnn.is_available()
                and hasattr(encoder, "encoder_fc") and hasattr(encoder, "input_size") and len(convs) > 0
                and len(convs) == len(relus) and all(isinstance(c, torch.nn.Conv2d) for c in convs)
                and all(isinstance(r, torch.nn.ReLU) for r in relus))

    @torch.no_grad()
    def __call__(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[-1] != self.size or images.shape[-2] != self.size:
            raise ValueError(f"FusedEncoder expects images (B, 3, {self.size}, {self.size}), got {tuple(images.shape)}")
        h = images.to("cpu", self.dtype, memory_format=torch.channels_last)
        for weight, bias, padding, stride, dilation, groups in self.layers:
            h = torch.ops.mkldnn._convolution_pointwise(h, weight, bias, padding, stride, dilation, groups,
                                                         "relu", [], "")
        return F.linear(h.flatten(1), self.fc_weight, self.fc_bias).float()


class MeshDepthRenderer:
    """Depth of an object model at particle poses, one RoI each, via a reused :class:`rbpf.render.Renderer`.

    All N RoIs are drawn in one instanced call into an atlas of N tiles
    (:meth:`rbpf.render.Renderer.render_depth_batch`); ``batched=False`` renders them one
    ``Renderer.render`` call at a time instead (the reference the batched path is tested against, and the
    "old" timing of the benchmark).

    Args:
        renderer: the (reused) renderer.
        model: the :class:`rbpf.objects.ObjectModel` being tracked.
        batched: one draw call for all RoIs (default) or one render call per RoI.
    """

    def __init__(self, renderer, model, batched: bool = True) -> None:
        self.renderer, self.model, self.batched = renderer, model, bool(batched)

    def __call__(self, R: Tensor, t: Tensor, intrinsics: list[Intrinsics]) -> Tensor:
        """Render depth at ``(R_i, t_i)`` under ``intrinsics[i]`` (e.g. ``K.crop(box_i, S)``).

        Shape: R (N, 3, 3), t (N, 3) → (N, h, w) float32 metres on ``t``'s device
        """
        if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (R.shape[0], 3) or len(intrinsics) != R.shape[0]:
            raise ValueError(f"MeshDepthRenderer needs R (N, 3, 3), t (N, 3) and N intrinsics, got R "
                             f"{tuple(R.shape)}, t {tuple(t.shape)} and {len(intrinsics)} intrinsics")
        T = np.tile(np.eye(4), (len(intrinsics), 1, 1))
        T[:, :3, :3] = R.detach().double().cpu().numpy()
        T[:, :3, 3] = t.detach().double().cpu().numpy()
        if self.batched:
            depth = self.renderer.render_depth_batch(self.model, T, intrinsics)
        else:
            depth = np.stack([self.renderer.render([(self.model, T[i])], K, depth_only=True).depth
                              for i, K in enumerate(intrinsics)])
        return torch.from_numpy(depth).to(t.device)
