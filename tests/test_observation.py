import math

import numpy as np
import pytest
import torch

from rbpf.camera import Intrinsics
from rbpf.filter.observation import (crop_rois, depth_likelihood, image_tensor, rotation_likelihood,
                                     rotation_posterior, translation_likelihood)


def test_crop_matches_analytic_ramp_and_cv2():
    cv2 = pytest.importorskip("cv2")
    h, w, s = 60, 80, 16
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    img = np.stack([u, v, u + v], -1)
    box = torch.tensor([[10.3, 5.7, 50.3, 45.7]])
    out = crop_rois(image_tensor(img), box, s)[0]
    k = torch.arange(s, dtype=torch.float32)
    expect_u = 10.3 + (k + 0.5) * 40.0 / s  # output pixel centre in input continuous coordinates
    assert torch.allclose(out[0], expect_u[None, :].expand(s, s), atol=1e-3)
    assert torch.allclose(out[1], (5.7 + (k + 0.5) * 40.0 / s)[:, None].expand(s, s), atol=1e-3)
    # cv2 (pixel i centred at i, as ours): output pixel k ↦ input x0 + (k + 0.5) · scale
    sc = 40.0 / s
    A = np.array([[sc, 0, 10.3 + 0.5 * sc], [0, sc, 5.7 + 0.5 * sc]], np.float32)
    ref = cv2.warpAffine(img, A, (s, s), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    assert np.allclose(out.permute(1, 2, 0).numpy(), ref, atol=1e-2)


def test_crop_matches_render_with_cropped_intrinsics():
    from rbpf.objects import default_object
    try:
        from rbpf.render import Renderer
        renderer = Renderer(160, 120)
    except RuntimeError as exc:
        pytest.skip(f"no offscreen OpenGL here: {exc}")
    model = default_object()
    K = Intrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    T = np.eye(4)
    T[:3, 3] = (0.01, -0.01, 0.6)
    full = renderer.render([(model, T)], K).color
    box = (40.0, 20.0, 120.0, 100.0)
    roi = renderer.render([(model, T)], K.crop(box, 40)).color
    crop = crop_rois(image_tensor(full), torch.tensor([box]), 40)[0].permute(1, 2, 0).numpy() * 255
    assert np.abs(crop - roi.astype(np.float32)).mean() < 6.0
    renderer.close()


def test_rotation_likelihood_gaussian_and_floor():
    sims = torch.tensor([[0.9, 0.8, -1.0], [0.85, 0.9, 0.0]])
    lik, best, best_bin, top = rotation_likelihood(sims.clone(), 0.1)
    assert float(top) == pytest.approx(0.9)
    assert torch.equal(best_bin, torch.tensor([0, 1]))
    assert lik[0, 0] == pytest.approx(1.0) and lik[1, 1] == pytest.approx(1.0)
    assert lik[0, 1] == pytest.approx(math.exp(-0.5 * (0.1 / 0.1) ** 2), rel=1e-5)
    assert lik[0, 2] == pytest.approx(math.exp(-64.0), rel=1e-4)  # floored, positive
    assert torch.allclose(translation_likelihood(lik), lik.sum(1))
    # in place on the similarity buffer
    buf = sims.clone()
    out, *_ = rotation_likelihood(buf, 0.1, out=buf)
    assert out.data_ptr() == buf.data_ptr() and torch.allclose(out, lik)


def test_rotation_posterior_gathers_priors():
    lik = torch.tensor([[1.0, 0.5], [0.2, 1.0], [1.0, 1.0]])
    prior = torch.tensor([[0.25, 0.75], [1.0, 0.0]])
    post, mass = rotation_posterior(lik, prior, torch.tensor([0, 0, 1]), torch.empty(3, 2))
    assert torch.allclose(post, torch.tensor([[0.25, 0.375], [0.05, 0.75], [1.0, 0.0]]))
    assert torch.allclose(mass, torch.tensor([0.625, 0.8, 1.0]))


def test_depth_likelihood_hand_case():
    rendered = torch.tensor([[[1.00, 1.00], [1.00, 0.0]],     # 3 drawn pixels
                             [[1.00, 1.00], [0.00, 0.0]]])
    observed = torch.tensor([[[1.01, 0.90], [1.04, 0.5]],    # 0.90: occluded (1.0 − 0.9 ≥ m)
                             [[1.00, 0.0], [0.00, 0.0]]])     # 0: missing → not visible
    lik, score, v, delta = depth_likelihood(rendered, observed, margin=0.05, tau=0.02, sigma=0.2)
    assert v.tolist() == pytest.approx([2 / 3, 1 / 2])
    assert delta.tolist() == pytest.approx([(0.5 + 1.0) / 2, 0.0])  # min(|Δz|/τ, 1) averaged over visible
    assert score.tolist() == pytest.approx([2 / 3 * 0.25, 0.5], rel=1e-5)
    assert lik[1] == pytest.approx(1.0)
    assert lik[0] == pytest.approx(math.exp(-0.5 * ((2 / 3 * 0.25 - 0.5) / 0.2) ** 2), rel=1e-5)
    nothing = depth_likelihood(torch.zeros(1, 2, 2), torch.ones(1, 2, 2), 0.05, 0.02, 0.2)
    assert float(nothing[1]) == 0.0


def test_free_space_violation_hand_case():
    """Rendered pixels in front of the measured surface by more than τ over all rendered pixels: an occluder
    (measured nearer) and a missing measurement (0) never count."""
    from rbpf.filter.observation import free_space_violation

    rendered = torch.tensor([[[1.00, 1.00], [1.00, 1.00]],     # 4 drawn
                             [[0.50, 0.50], [0.50, 0.00]]])    # 3 drawn: a pose 0.5 m too near
    observed = torch.tensor([[[1.01, 1.10], [0.40, 0.00]],    # on the surface, behind by 0.1 > τ, occluder, missing
                             [[1.00, 1.00], [0.52, 1.00]]])    # the last one not drawn
    share = free_space_violation(rendered, observed, tau=0.05)
    assert share.tolist() == pytest.approx([1 / 4, 2 / 3])
    assert float(free_space_violation(torch.zeros(1, 2, 2), torch.ones(1, 2, 2), 0.05)) == 0.0  # nothing drawn
    with pytest.raises(ValueError, match="tau"):
        free_space_violation(rendered, observed, 0.0)


def test_gaussian_likelihood_in_place_hand_case():
    from rbpf.filter.observation import gaussian_likelihood_
    sigma = 0.1
    k = 1.0 / (sigma * math.sqrt(2.0))
    z = torch.tensor([[0.9, 0.8, -1.0]]) * k
    out = gaussian_likelihood_(z, torch.tensor(0.9 * k))
    assert out.data_ptr() == z.data_ptr()
    assert out[0, 0] == pytest.approx(1.0)
    assert out[0, 1] == pytest.approx(math.exp(-0.5), rel=1e-5)
    assert out[0, 2] == pytest.approx(math.exp(-64.0), rel=1e-4)


def test_rotation_posterior_in_place_on_the_likelihood():
    lik = torch.tensor([[1.0, 0.5], [0.2, 1.0], [1.0, 1.0]])
    prior = torch.tensor([[0.25, 0.75], [1.0, 0.0]])
    index = torch.tensor([0, 0, 1])
    expect, expect_mass = rotation_posterior(lik, prior, index, torch.empty(3, 2))
    buf = lik.clone()
    post, mass = rotation_posterior(buf, prior, index, buf)
    assert post.data_ptr() == buf.data_ptr()
    assert torch.allclose(post, expect) and torch.allclose(mass, expect_mass)


def test_fused_encoder_matches_the_autoencoder():
    from rbpf.autoencoder import AutoEncoder
    from rbpf.filter.observation import FusedEncoder
    from rbpf.precision import native_bf16
    torch.manual_seed(0)
    ae = AutoEncoder(32, (4, 8, 8, 16), 12).eval()
    if not FusedEncoder.supports(ae, "cpu"):
        pytest.skip("torch built without oneDNN")
    x = torch.rand(5, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = ae.encode(x)
    exact = FusedEncoder(ae, torch.float32, batch=64)(x)  # packing hint ≠ batch size
    assert exact.dtype == torch.float32 and torch.allclose(exact, ref, atol=1e-5)
    if native_bf16("cpu"):
        bf16 = FusedEncoder(ae, torch.bfloat16, batch=5)(x)
        assert torch.allclose(bf16, ref, atol=2e-2 * float(ref.abs().max()))
    else:  # an AVX2 CPU: a clear refusal, not oneDNN's error from inside
        with pytest.raises(ValueError, match="no native bfloat16"):
            FusedEncoder(ae, torch.bfloat16, batch=5)
    assert not FusedEncoder.supports(torch.nn.Linear(3, 3), "cpu")
    with pytest.raises(ValueError, match="FusedEncoder expects images"):
        FusedEncoder(ae, torch.float32)(torch.rand(2, 3, 16, 16))


def test_box_likelihood_hand_values():
    from rbpf.filter.observation import box_likelihood

    got = box_likelihood(torch.tensor([1.0, 0.9, 0.5]), 0.1)
    assert got.tolist() == pytest.approx([1.0, math.exp(-0.5), math.exp(-12.5)], rel=1e-5)
    # no overlap at a small σ: exp(−0.5 · (1 / 0.02)²) = exp(−1250) would underflow to 0; the floor is exp(−64)
    assert box_likelihood(torch.tensor([0.0]), 0.02).item() == pytest.approx(math.exp(-64.0), rel=1e-5, abs=0.0)
    with pytest.raises(ValueError, match="sigma"):
        box_likelihood(torch.tensor([1.0]), 0.0)
