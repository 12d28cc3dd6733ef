"""Tracking accuracy on the synthetic test sequence with the encoder trained in the session fixture.

Ground truth is used only for evaluation and (as the detector stand-in) for the 2D boxes. Floors are the
values measured on this machine with a margin; each test prints what it measured.
"""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import OCCLUSION, SEQUENCE_OVERRIDES, TRAIN_OVERRIDES, compose
from datamodules.bop import read_estimates
from trainers.track import track

PARTICLES = "filter.num_particles=100"
# Floors: the values measured with the fixture encoder (cpu-recipe steps: 900 until 2026-12-21, 600 until
# 2026-12-25, 400 since), with margin. The 400-step fixture (AVX2 fp32, 2026-12-25): RGB ADD AUC 76.5 (77 % of
# the visible frames within a tenth of the diameter), rotation 5.9° against the single frame's 8.5°, translation
# 0.82 vs 1.52 cm, RGB-D 85.4, single frame 70.6; lost at frames 18 and 24, and after the occlusion back to
# about 3× its level before (0.3–1.4 cm before, 0.7–1.8 cm after): the recovery test passes by its 0.3 d clause.
# The 600-step fixture (AVX-512 bf16, 2026-12-21, the box likelihood on): RGB ADD AUC
# 70.5 (63 % of the visible frames within a tenth of the diameter), rotation 5.0° against the single frame's
# 10.3°, translation 0.88 vs 1.60 cm, RGB-D 80.0, single frame 68.0. The 900-step one, measured (seed 0): RGB
# ADD < 10 % of the diameter on 30 % of the visible frames, ADD AUC 64.1, median rotation error 6.6°, translation
# 2.7 cm; RGB-D ADD AUC 86.5; single frame 68.4 (rotation 9.5°); lost at the
# start of the full occlusion (frames 18-23) and re-initialised after it, median ADD back to 1.95× its level
# before the occlusion (2.0 → 3.9 cm, 0.27 d) within ten frames. The same recipe trained in float32 on an AVX2
# CPU (no native bf16): RGB ADD AUC 73.9, 0.48 cm before the occlusion and 3.0 cm (0.20 d, 6.2×) after it — so
# recovery is "within 2.5× the level before, or within 0.3 d" (a very accurate start must not fail it).
# Trained in bf16 on AVX-512 without AMX (2026-12-20): RGB ADD AUC 72.1 (43 % of the visible frames within a
# tenth of the diameter), rotation 4.8° against the single frame's 8.4°, RGB-D 82.9, single frame 69.8.
# RGB_ACC_FLOOR: far below the 400-step fixture's 77 % (AVX2 fp32) and the 600-step one's 63 % (bf16), 13 points
# below the lowest bf16 share measured (43 %, 900 steps, 2026-12-20); the 900-step seed-0 run's 30 % (before
# 2026-12-21) sits on it. The AUC floors are the targets (RGB 50, RGB-D 70).
RGB_ACC_FLOOR = 0.30
RGB_AUC_FLOOR = 50.0
RGBD_AUC_FLOOR = 70.0
RECOVERY_RATIO = 2.5
RECOVERY_DIAMETERS = 0.3
RECOVERY_FRAMES = 10
# The fixture encoder on 100 held-out views, clean / held-out backgrounds: 98 / 52 % (AMX bf16, threshold 0.65,
# balanced error 0.135), 99 / 42 % (AVX2 fp32, 2026-12-18), 99 / 42 % (AVX-512 bf16, threshold 0.58, balanced
# error 0.125, 2026-12-20); at 600 steps 99 / 44 % (threshold 0.52, balanced error 0.135, 2026-12-21); at 400
# steps 97 / 38 % (AVX2 fp32, threshold 0.60, balanced error 0.140, 2026-12-25). Floors below the lowest: clean by
# 7 points, held-out by 10 (~2 binomial std at n = 100, p = 0.38). Random lights alone (lookup_factors, 60 views):
# 93.3 % at 400 steps, 95.0 % at 300; floor 5 views below.
CLEAN_LOOKUP_FLOOR = 0.90
HELDOUT_LOOKUP_FLOOR = 0.28
LIGHTS_LOOKUP_FLOOR = 0.85
LOST_CALIBRATION_ERROR = 0.25

def _run(track_overrides, root: Path, name: str, extra: list[str]) -> dict:
    cfg = compose("track", track_overrides + [PARTICLES, "output.plots=false"] + extra)
    run_dir = root / name
    metrics = track(cfg, run_dir)
    dist = np.load(run_dir / "distances.npz")
    with (run_dir / "diagnostics.csv").open() as f:
        diag = list(csv.DictReader(f))
    return {"metrics": metrics, "add": dist["add"], "diameter": float(dist["diameter"]), "diag": diag, "dir": run_dir}


@pytest.fixture(scope="module")
def runs(track_overrides, tmp_path_factory):
    root = tmp_path_factory.mktemp("accuracy")
    return {"rgb": _run(track_overrides, root, "rgb", ["filter=rgb"]),
            "rgbd": _run(track_overrides, root, "rgbd", ["filter=rgbd"]),
            "single_frame": _run(track_overrides, root, "single_frame", ["filter=single_frame"]),
            "root": root}


def test_fixture_encoder_tells_rotations_apart(trained_models):
    import torch

    from rbpf.codebook import Codebook

    codes = Codebook.load(trained_models / "codebook.pt").codes
    sims = codes[torch.randperm(len(codes), generator=torch.Generator().manual_seed(0))[:256]] @ codes.T
    spread = float(torch.quantile(sims.flatten()[:500000], 0.01))
    print(f"\n1st percentile of codebook cosine similarities: {spread:.4f}")
    assert spread < 0.9, f"the fixture encoder collapsed: 99% of codebook pairs have cosine >= {spread:.4f}"


def test_fixture_encoder_generalises_to_heldout_backgrounds(trained_models):
    from rbpf.codebook import Codebook

    meta = Codebook.load(trained_models / "codebook.pt").meta
    lookup = {k: meta["lookup"][k]["share_within"] for k in ("clean", "augmented", "heldout")}
    print(f"\nfixture lookup within 15°: {lookup}; calibrated lost threshold {meta['lost_threshold']:.3f} "
          f"(balanced error {meta['lost_calibration']['balanced_error']:.3f})")
    assert lookup["heldout"] >= HELDOUT_LOOKUP_FLOOR
    assert lookup["clean"] >= CLEAN_LOOKUP_FLOOR
    assert 0.0 < meta["lost_threshold"] < 1.0 and meta["lost_calibration"]["balanced_error"] <= LOST_CALIBRATION_ERROR


def test_fixture_encoder_puts_the_object_at_its_true_depth(trained_models, sequence_cache):
    """trainers.generalisation.sequence_depth_profile on the test sequence: the RoI of the true translation scores
    best at the true depth (the banana's 600-step encoder peaked at 0.65–0.85 of it, and its RGB filter settled
    there). Measured with three 900-step fixture encoders: median peak 1.0 in each, the mean best similarity at the
    true depth above that at 0.75× and 1.3× by 0.30 / 0.34 / 0.24; the 600-step one 1.0 and 0.30; the 400-step one
    1.0 and 0.22 (300 steps: 0.21); floor 0.12."""
    from omegaconf import OmegaConf

    from datamodules.synthetic import synthetic_scene
    from rbpf.api import load_models
    from rbpf.objects import load_object
    from trainers.generalisation import sequence_depth_profile
    from trainers.track import sequence_config

    cfg = compose("track", SEQUENCE_OVERRIDES)
    obj = load_object(OmegaConf.to_container(cfg.object, resolve=True))
    encoder, book = load_models(trained_models, obj)
    scene = synthetic_scene(sequence_config(cfg), obj, sequence_cache)
    p = sequence_depth_profile(encoder, book, scene, frames=(0, 5, 10, 15, 25, 30))
    best = dict(zip(p["factors"], p["mean_best"]))
    print(f"\nfixture depth profile (mean best similarity per depth factor): {best}; peaks {p['peak']}")
    assert 0.93 <= p["peak_median"] <= 1.07
    assert best[1.0] - max(best[0.75], best[1.3]) >= 0.12


def test_lookup_factors_take_one_augmentation_at_a_time(trained_models):
    """trainers.generalisation.lookup_factors on the fixture encoder: one share per factor, the same rotations for
    every factor, and lookup with random lights alone nearly as good as on clean views."""
    from rbpf.api import load_models
    from trainers.generalisation import lookup_factors
    from trainers.jobs import build_object
    from trainers.train import build_view

    cfg = compose("train", TRAIN_OVERRIDES + [f"paths.models={trained_models}"])
    obj = build_object(cfg.object)
    view = build_view(cfg, obj)
    encoder, book = load_models(trained_models, obj)
    shares = lookup_factors(cfg, obj, view, encoder, book, n=60)
    print("\nfixture lookup by factor:", {k: round(v, 3) for k, v in shares.items()})
    assert list(shares) == ["lights only", "shift (training)", "shift (held-out)", "zoom (held-out)", "occluders",
                            "colour, blur, noise", "training backgrounds", "held-out backgrounds", "held-out, all"]
    assert all(0.0 <= v <= 1.0 for v in shares.values())
    assert shares["lights only"] >= LIGHTS_LOOKUP_FLOOR


def test_rgb_tracking_beats_the_single_frame_baseline_in_rotation(runs):
    rgb, single = runs["rgb"]["metrics"], runs["single_frame"]["metrics"]
    print(f"\nADD AUC: RGB {rgb['add_auc']:.1f}, single frame {single['add_auc']:.1f}; median rotation error RGB "
          f"{rgb['rot_err_deg']:.1f}°, single frame {single['rot_err_deg']:.1f}°; translation {rgb['trans_err_cm']:.2f} "
          f"vs {single['trans_err_cm']:.2f} cm")
    # the tracking-vs-single-image claim holds for rotation (medians over the same frames, those the detector
    # stand-in sees: the filter's predictions while the object is hidden are not scored, and the single frame's
    # missing estimates count as failures); in ADD the single frame reads its translation from the exact amodal
    # box of the detector stand-in every frame, which RGB tracking does not use after a start
    assert rgb["rot_err_deg"] < single["rot_err_deg"]


def _visible(n: int) -> np.ndarray:
    hidden = np.zeros(n, bool)
    hidden[OCCLUSION[0]:OCCLUSION[0] + OCCLUSION[1]] = True
    return ~hidden


def test_rgb_filter_keeps_add_below_a_tenth_of_the_diameter(runs):
    r = runs["rgb"]
    ok = r["add"] < 0.1 * r["diameter"]
    share = float(ok[_visible(len(ok))].mean())
    print(f"\nRGB: ADD < 10% diameter on {share:.1%} of the visible frames ({ok.mean():.1%} of all); "
          f"ADD AUC {r['metrics']['add_auc']:.1f}, median rot err {r['metrics']['rot_err_deg']:.1f} deg, "
          f"trans err {r['metrics']['trans_err_cm']:.2f} cm")
    assert share >= RGB_ACC_FLOOR
    assert r["metrics"]["add_auc"] >= RGB_AUC_FLOOR


def test_rgbd_is_more_accurate_than_rgb_on_the_same_sequence(runs):
    rgb, rgbd = runs["rgb"], runs["rgbd"]
    vis = _visible(len(rgb["add"]))
    # medians: one poor re-initialisation (RGB-D, fixture trained in bf16: two frames at 32 cm while the object
    # comes out from behind the occluder, flagged lost the next frame) outweighs 28 good frames in a mean
    med_rgb, med_rgbd = float(np.median(rgb["add"][vis])), float(np.median(rgbd["add"][vis]))
    print(f"\nmedian ADD on visible frames: RGB {100 * med_rgb:.2f} cm, RGB-D {100 * med_rgbd:.2f} cm; "
          f"AUC RGB {rgb['metrics']['add_auc']:.1f}, RGB-D {rgbd['metrics']['add_auc']:.1f}")
    assert med_rgbd < med_rgb
    assert rgbd["metrics"]["add_auc"] > rgb["metrics"]["add_auc"] and rgbd["metrics"]["add_auc"] >= RGBD_AUC_FLOOR


def test_full_occlusion_is_reported_lost_and_tracking_recovers(runs):
    r = runs["rgb"]
    start, length = OCCLUSION
    end = start + length
    lost = np.array([row["lost"] == "True" for row in r["diag"]])
    reinit = np.array([row["reinit"] == "True" for row in r["diag"]])
    print(f"\nlost frames {np.flatnonzero(lost).tolist()}, re-initialised at {np.flatnonzero(reinit).tolist()}, "
          f"ADD (cm) {np.round(100 * r['add'], 1).tolist()}")
    assert lost[start:end].any(), "the filter never reported lost while the object was hidden"
    assert reinit[end:].any(), "no re-initialisation after the occlusion"
    before = float(np.median(r["add"][:start]))
    after = r["add"][end + 2:end + RECOVERY_FRAMES]
    assert float(np.median(after)) <= max(RECOVERY_RATIO * before, RECOVERY_DIAMETERS * r["diameter"]), \
        "the error did not come back to its level before the occlusion"
    assert float(np.median(after)) <= 0.4 * r["diameter"]  # measured 0.27 d
    assert r["metrics"]["reinit_count"] >= 2  # the first frame and at least once after the occlusion

def test_same_seed_gives_identical_estimates(runs, track_overrides):
    again = _run(track_overrides, runs["root"], "rgb_again", ["filter=rgb", "track.max_frames=12"])
    a = read_estimates(runs["rgb"]["dir"] / "estimates.csv")[:12]
    b = read_estimates(again["dir"] / "estimates.csv")
    assert [r["im_id"] for r in a] == [r["im_id"] for r in b] == list(range(12))
    for ra, rb in zip(a, b):
        assert np.array_equal(ra["R"], rb["R"]) and np.array_equal(ra["t"], rb["t"]) and ra["score"] == rb["score"]
    other = _run(track_overrides, runs["root"], "rgb_seed1", ["filter=rgb", "track.max_frames=12", "seed=1"])
    c = read_estimates(other["dir"] / "estimates.csv")
    assert any(not np.array_equal(ra["t"], rc["t"]) for ra, rc in zip(a, c))
    assert json.loads((again["dir"] / "metrics.json").read_text())["n_frames"] == 12
