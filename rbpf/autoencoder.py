"""The Augmented Auto-Encoder (Sundermeyer et al.) used by PoseRBPF as its rotation observation model,
and its top-k (bootstrapped) L2 reconstruction loss.

Convention:
    Images are float tensors in [0, 1], channels first, RGB: ``(B, 3, S, S)`` with ``S`` divisible by 16.
    Codes are raw (not normalised); the codebook normalises them.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from rbpf.io import load_torch, save_torch

__all__ = ["AutoEncoder", "BinomialBlur", "topk_l2_loss", "code_consistency_loss", "view_thumbnails", "zoom_images", "zoom_out_images", "wrong_scale_images", "topk_for_size", "save_autoencoder", "load_autoencoder", "load_encoder"]


class AutoEncoder(nn.Module):
    """Encoder: 4 × (conv 5×5, stride 2, padding 2, ReLU) → flatten → linear → code. Decoder mirrors it:
    linear → reshape → 4 × transposed conv 5×5 stride 2 (ReLU between) → sigmoid, 3 channels.

    Args:
        input_size: side ``S`` of the square input (128 in the paper; must be divisible by 16).
        channels: encoder channel widths (the decoder uses them reversed).
        code_dim: size ``D`` of the latent code.
        norm: ``None`` (the paper's network) or ``'batch'``: BatchNorm after every convolution but the last
            decoder layer (trains in far fewer steps; eval mode uses the running statistics).
        antialias: a fixed 3×3 binomial low-pass before every strided encoder convolution (anti-aliased
            subsampling, Zhang 2019, "Making convolutional networks shift-invariant again"), so that a code moves
            less when the crop shifts by a few pixels. False: the paper's network.

    Shape: x (B, 3, S, S) in [0, 1] → reconstruction (B, 3, S, S) in [0, 1], code (B, D)
    """

    def __init__(self, input_size: int = 128, channels=(128, 256, 256, 512), code_dim: int = 128,
                 norm: str | None = None, antialias: bool = False) -> None:
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if input_size <= 0 or input_size % 16:
            raise ValueError(f"AutoEncoder input_size must be a positive multiple of 16, got {input_size}")
        if len(channels) != 4 or min(channels) <= 0:
            raise ValueError(f"AutoEncoder channels must be 4 positive widths, got {channels}")
        if norm not in (None, "batch"):
            raise ValueError(f"AutoEncoder norm must be None or 'batch', got {norm!r}")
        self.input_size, self.channels, self.code_dim, self.norm = int(input_size), channels, int(code_dim), norm
        self.antialias = bool(antialias)
        self.bottleneck = self.input_size // 16
        flat = channels[-1] * self.bottleneck**2

        layers, c_in = [], 3
        for c in channels:
            if self.antialias:
                layers.append(BinomialBlur(c_in))
            layers += [nn.Conv2d(c_in, c, 5, stride=2, padding=2), *self._norm(c), nn.ReLU(inplace=True)]
            c_in = c
        self.encoder_conv = nn.Sequential(*layers)
        self.encoder_fc = nn.Linear(flat, self.code_dim)

        self.decoder_fc = nn.Linear(self.code_dim, flat)
        outs = list(reversed(channels[:-1])) + [3]
        layers, c_in = [], channels[-1]
        for i, c in enumerate(outs):
            layers.append(nn.ConvTranspose2d(c_in, c, 5, stride=2, padding=2, output_padding=1))
            layers += [*self._norm(c), nn.ReLU(inplace=True)] if i < len(outs) - 1 else [nn.Sigmoid()]
            c_in = c
        self.decoder_conv = nn.Sequential(*layers)

    def _norm(self, c: int) -> list:
        return [nn.BatchNorm2d(c)] if self.norm == "batch" else []

    def hparams(self) -> dict:
        """The constructor arguments (saved with the weights)."""
        out = {"input_size": self.input_size, "channels": list(self.channels), "code_dim": self.code_dim,
               "norm": self.norm}
        if self.antialias:  # files of networks without it stay as they were
            out["antialias"] = True
        return out

    def encode(self, x: Tensor) -> Tensor:
        """Raw (un-normalised) codes. Shape: (B, 3, S, S) → (B, D)"""
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[-1] != self.input_size or x.shape[-2] != self.input_size:
            raise ValueError(f"AutoEncoder expects images (B, 3, {self.input_size}, {self.input_size}), got {tuple(x.shape)}")
        return self.encoder_fc(self.encoder_conv(x).flatten(1))

    def decode(self, code: Tensor) -> Tensor:
        """Reconstruction from codes. Shape: (B, D) → (B, 3, S, S)"""
        h = self.decoder_fc(code).relu().view(-1, self.channels[-1], self.bottleneck, self.bottleneck)
        return self.decoder_conv(h)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        code = self.encode(x)
        return self.decode(code), code


class BinomialBlur(nn.Module):
    """Fixed depthwise ``[1 2 1]ᵀ[1 2 1] / 16`` low-pass, reflect-padded (same size out): the anti-aliasing
    filter of :class:`AutoEncoder` ``antialias``. No parameters; a constant image stays constant.

    Shape: (B, C, H, W) → (B, C, H, W)
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        k = torch.tensor([1.0, 2.0, 1.0])
        self.channels = int(channels)
        self.register_buffer("kernel", (torch.outer(k, k) / 16).expand(self.channels, 1, 3, 3).clone(),
                             persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        x = nn.functional.pad(x, (1, 1, 1, 1), mode="reflect")
        return nn.functional.conv2d(x, self.kernel.to(x.dtype), groups=self.channels)


def topk_l2_loss(recon: Tensor, target: Tensor, k: int) -> Tensor:
    """Bootstrapped L2: per image, the mean of the ``k`` largest per-pixel squared errors (summed over the
    channels), averaged over the batch. Focuses the loss on the hardest pixels (edges, texture).

    Args:
        recon, target: images of equal shape.
        k: pixels kept per image; clipped to the pixel count.

    Returns:
        scalar loss (float32).

    Shape: recon, target (B, C, H, W) → ()
    """
    if recon.shape != target.shape or recon.ndim != 4:
        raise ValueError(f"topk_l2_loss needs equal (B, C, H, W) shapes, got {tuple(recon.shape)} and {tuple(target.shape)}")
    if k <= 0:
        raise ValueError(f"topk_l2_loss k must be positive, got {k}")
    err = (recon.float() - target.float()).square().sum(dim=1).flatten(1)
    k = min(int(k), err.shape[1])
    return err.topk(k, dim=1, sorted=False).values.mean()


def code_consistency_loss(codes: Tensor, anchors: Tensor, targets: Tensor, temperature: float = 0.1,
                          same_view_cosine: float = 0.995, hard_negatives: Tensor | None = None,
                          hard_queries: Tensor | None = None, queue_codes: Tensor | None = None,
                          queue_thumbs: Tensor | None = None, negative_queries: Tensor | None = None,
                          forward_anchors: Tensor | None = None) -> Tensor:
    """Symmetric InfoNCE between the codes of augmented inputs and the codes of their clean targets, with
    the other clean targets of the batch as negatives — the property the tracker relies on, trained
    directly: the cosine similarity of a crop's code to the code of its own clean view must beat its
    similarity to every other view's code, whatever the background, light and occluders.

    The reconstruction loss alone asks only that the decoder can tell codes apart; it is satisfied by codes
    that share one dominant direction (a collapsed codebook, cosine ≥ 0.96 between all views) and it never
    compares a code to the code of the clean view, so a background can move a code further than a rotation
    does. This term acts on the cosine geometry matching uses. Negatives whose clean targets are (nearly) the
    same image — symmetric objects, views a few degrees apart — are left out (image cosine ≥
    ``same_view_cosine``).

    Args:
        codes: raw codes of the augmented inputs.
        anchors: raw codes of the clean targets (same order).
        targets: the clean target images (to find same-looking views).
        temperature: softmax temperature on cosine similarities.
        hard_negatives: optional raw codes of one more negative for each of the first H inputs (e.g. its own
            clean view zoomed, see :func:`zoom_images`): the input's code must be closer to its clean view than
            to that one.
        hard_queries: optional raw codes of one more query for each of the first H clean views (e.g. its
            augmented input zoomed in: the crop a particle too far away sees, with less background): the clean
            view's code must be closer to its input at the right scale than to that one.
        queue_codes: optional codes of clean views of earlier batches (a memory bank, MoCo-style; detached):
            more negatives for every input, so its code must beat thousands of other views, as in a codebook
            lookup, not only the batch's. Entries whose view looks the same as the input's (thumbnail cosine ≥
            ``same_view_cosine``) are left out.
        queue_thumbs: the unit-norm thumbnails of the queued views (see :func:`view_thumbnails`), needed with
            ``queue_codes``.
        negative_queries: optional raw codes of crops that show no clean view at its scale (e.g. inputs at a
            wrong scale, see :func:`wrong_scale_images`: what a RoI too near or too far sees): negatives of
            *every* clean view, which must be closer to its own input than to any of them.
        forward_anchors: optional codes of the same clean views from another encoder, for the forward
            direction (input → views: its positive and its batch negatives) instead of ``anchors``; the backward
            direction keeps ``anchors``. MoCo's form with a momentum encoder (``loss.code_momentum``): the input
            is then compared with one encoder's codes only — its own view's, the batch's and the bank's (pass
            ``hard_negatives`` and ``queue_codes`` from that encoder too) — so no offset between the two encoders'
            codes can tell the bank's negatives from the positive.

    Returns:
        scalar loss (float32); ``log B`` for codes that carry no information.

    Shape: codes, anchors, forward_anchors (B, D); targets (B, C, H, W); hard_negatives, hard_queries (H ≤ B, D);
        queue_codes (Q, D); queue_thumbs (Q, P); negative_queries (M, D) → ()
    """
    if codes.shape != anchors.shape or codes.ndim != 2 or targets.shape[0] != codes.shape[0]:
        raise ValueError(f"code_consistency_loss needs codes and anchors (B, D) and B targets, got "
                         f"{tuple(codes.shape)}, {tuple(anchors.shape)}, {tuple(targets.shape)}")
    if forward_anchors is not None and forward_anchors.shape != anchors.shape:
        raise ValueError(f"code_consistency_loss needs forward_anchors shaped as anchors {tuple(anchors.shape)}, got "
                         f"{tuple(forward_anchors.shape)}")
    for name, extra in (("hard_negatives", hard_negatives), ("hard_queries", hard_queries)):
        if extra is not None and (extra.ndim != 2 or extra.shape[1] != codes.shape[1] or len(extra) > len(codes)):
            raise ValueError(f"code_consistency_loss needs {name} (H, {codes.shape[1]}) with H <= {len(codes)}, got "
                             f"{tuple(extra.shape)}")
    if not temperature > 0:
        raise ValueError(f"code_consistency_loss temperature must be > 0, got {temperature}")
    q = nn.functional.normalize(codes.float(), dim=-1)
    k = nn.functional.normalize(anchors.float(), dim=-1)
    logits = q @ k.T / temperature
    with torch.no_grad():
        t = nn.functional.normalize(targets.float().flatten(1), dim=-1)
        same = (t @ t.T) >= same_view_cosine
        same.fill_diagonal_(False)
    logits = logits.masked_fill(same, float("-inf"))
    labels = torch.arange(len(q), device=q.device)
    back = logits.T
    if forward_anchors is not None:
        kf = nn.functional.normalize(forward_anchors.float(), dim=-1)
        logits = (q @ kf.T / temperature).masked_fill(same, float("-inf"))
    if hard_queries is not None:
        hq = nn.functional.normalize(hard_queries.float(), dim=-1)
        back = torch.cat((back, _first_rows((k[:len(hq)] * hq).sum(-1, keepdim=True) / temperature, len(k))), dim=1)
    if negative_queries is not None:
        if negative_queries.ndim != 2 or negative_queries.shape[1] != q.shape[1]:
            raise ValueError(f"code_consistency_loss needs negative_queries (M, {q.shape[1]}), got "
                             f"{tuple(negative_queries.shape)}")
        nq = nn.functional.normalize(negative_queries.float(), dim=-1)
        back = torch.cat((back, k @ nq.T / temperature), dim=1)
    back = nn.functional.cross_entropy(back, labels)
    if hard_negatives is not None:
        h = nn.functional.normalize(hard_negatives.float(), dim=-1)
        logits = torch.cat((logits, _first_rows((q[:len(h)] * h).sum(-1, keepdim=True) / temperature, len(q))), dim=1)
    if queue_codes is not None and len(queue_codes):
        if queue_thumbs is None or len(queue_thumbs) != len(queue_codes) or queue_codes.shape[1] != q.shape[1]:
            raise ValueError(f"code_consistency_loss needs queue_codes (Q, {q.shape[1]}) and Q queue_thumbs, got "
                             f"{tuple(queue_codes.shape)} and {None if queue_thumbs is None else tuple(queue_thumbs.shape)}")
        extra = q @ nn.functional.normalize(queue_codes.float(), dim=-1).T / temperature
        with torch.no_grad():
            same_q = view_thumbnails(targets) @ queue_thumbs.float().T >= same_view_cosine
        logits = torch.cat((logits, extra.masked_fill(same_q, float("-inf"))), dim=1)
    return 0.5 * (nn.functional.cross_entropy(logits, labels) + back)


def _first_rows(column: Tensor, n: int) -> Tensor:
    """``column`` (H, 1) padded to (n, 1) with −inf: rows without a hard example add nothing to the softmax."""
    if len(column) == n:
        return column
    return torch.cat((column, column.new_full((n - len(column), 1), float("-inf"))))


#: Side of the thumbnails that tell same-looking views apart in the code loss's memory bank.
THUMB_SIZE = 16


def view_thumbnails(images: Tensor) -> Tensor:
    """Unit-norm ``THUMB_SIZE``² thumbnails of views (area average), flattened: the image cosine with which
    :func:`code_consistency_loss` leaves same-looking queued views out of the negatives.

    Shape: (B, C, H, W) → (B, C·THUMB_SIZE²)
    """
    small = nn.functional.adaptive_avg_pool2d(images.float(), THUMB_SIZE)
    return nn.functional.normalize(small.flatten(1), dim=-1)


def zoom_images(images: Tensor, factors: Tensor) -> Tensor:
    """Each image zoomed about its centre by its factor (> 1 enlarges), black outside: what a RoI at the
    wrong depth shows (side ∝ z0/z). Shape: images (B, C, H, W), factors (B,) → (B, C, H, W)"""
    theta = torch.zeros(len(images), 2, 3, dtype=torch.float32, device=images.device)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0 / factors.float()
    grid = nn.functional.affine_grid(theta, list(images.shape), align_corners=False)
    return nn.functional.grid_sample(images.float(), grid, mode="bilinear", padding_mode="zeros",
                                     align_corners=False).to(images.dtype)


def zoom_out_images(images: Tensor, factors: Tensor, surroundings: Tensor) -> Tensor:
    """Each image shrunk about its centre by its factor (< 1), the border it leaves filled from ``surroundings``
    (bilinear weights at the seam): what a RoI too near the camera shows — the object smaller, with more of
    the scene around it. Shape: images, surroundings (B, C, H, W); factors (B,) in (0, 1] → (B, C, H, W)"""
    if images.shape != surroundings.shape:
        raise ValueError(f"zoom_out_images needs surroundings of the images' shape {tuple(images.shape)}, "
                         f"got {tuple(surroundings.shape)}")
    if not bool(((factors > 0) & (factors <= 1)).all()):
        raise ValueError(f"zoom_out_images needs factors in (0, 1], got {factors.tolist()}")
    inside = zoom_images(torch.ones_like(images[:, :1], dtype=torch.float32), factors)
    return (zoom_images(images, factors).float() + (1.0 - inside) * surroundings.float()).to(images.dtype)


def wrong_scale_images(images: Tensor, lo: float, hi: float, generator: torch.Generator | None = None) -> Tensor:
    """Each image at a wrong scale ``s = 1 − U(lo, hi)``: the even-indexed ones shrunk by ``s`` over the next
    image of the batch (cyclically) as surroundings (:func:`zoom_out_images`: a RoI too near the camera), the
    odd-indexed ones enlarged by ``1 / s`` (:func:`zoom_images`: a RoI too far).

    Shape: images (B, C, H, W) → (B, C, H, W)
    """
    s = 1.0 - (lo + (hi - lo) * torch.rand(len(images), generator=generator))
    s = s.to(images.device)
    out = torch.empty_like(images)
    even, odd = slice(0, None, 2), slice(1, None, 2)
    out[even] = zoom_out_images(images[even], s[even], images.roll(-1, 0)[even])
    if len(images) > 1:
        out[odd] = zoom_images(images[odd], 1.0 / s[odd])
    return out


def topk_for_size(k_at_128: int, size: int) -> int:
    """Scale a top-k pixel count given for 128² inputs to ``size``² inputs (proportional to pixel count)."""
    return max(1, int(round(k_at_128 * (size * size) / (128 * 128))))


def save_autoencoder(model: AutoEncoder, path: str | Path, extra: dict | None = None) -> Path:
    """Save weights + hyper-parameters (and optional metadata) so :func:`load_autoencoder` can rebuild it."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return save_torch({"hparams": model.hparams(), "state_dict": state, "extra": dict(extra or {})}, path)


def load_autoencoder(checkpoint_path: str | Path, device="cpu") -> AutoEncoder:
    """Rebuild an :class:`AutoEncoder` in eval mode from a file of :func:`save_autoencoder` or a Lightning
    checkpoint of ``trainers.autoencoder.AAEModule`` (weights under ``model.``); ``.extra`` holds the metadata
    saved with the weights (empty for a Lightning checkpoint)."""
    path = Path(checkpoint_path)
    blob = load_torch(path, "auto-encoder checkpoint")
    if not isinstance(blob, dict):
        raise ValueError(f"{path} is neither a save_autoencoder file nor an AAEModule Lightning checkpoint")
    if "hparams" in blob:
        hparams, state = blob["hparams"], blob["state_dict"]
    elif "hyper_parameters" in blob and "model" in blob["hyper_parameters"]:
        m = blob["hyper_parameters"]["model"]
        hparams = {"input_size": m["input_size"], "channels": list(m["channels"]), "code_dim": m["code_dim"],
                   "norm": m.get("norm"), "antialias": bool(m.get("antialias", False))}
        state = {k[len("model."):]: v for k, v in blob["state_dict"].items() if k.startswith("model.")}
    else:
        raise ValueError(f"{path} is neither a save_autoencoder file nor an AAEModule Lightning checkpoint")
    model = AutoEncoder(**hparams)
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(f"{path}: weights do not fit the saved architecture {hparams} "
                         f"({str(err).splitlines()[0]})") from None
    model.extra = dict(blob.get("extra", {}))  # the metadata saved with the weights (training step, keys, …)
    return model.to(device).eval()


def load_encoder(checkpoint_path: str | Path, device="cpu") -> AutoEncoder:
    """The agreed entry point for trackers: :func:`load_autoencoder` (eval mode; use ``.encode``)."""
    return load_autoencoder(checkpoint_path, device)
