"""Frame-rate benchmark of the particle filter: ``python -m rbpf.benchmark [--quick]``.

Times every stage (crop, encode, match, likelihood, blur, resample, estimate, depth render) and the frame
rate for 50/100/200/400 particles, RGB and RGB-D, fp32 vs bf16, at the full 5° grid and the full 128²
auto-encoder. Weights and codebook are random (timing only: costs do not depend on the values, except that
random weights keep nearly all particles distinct after resampling, the worst case for the blur). Writes
``outputs/bench/filter.json`` with a description of the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from rbpf.autoencoder import AutoEncoder
from rbpf.camera import Intrinsics
from rbpf.codebook import CanonicalView, Codebook
from rbpf.filter import FilterConfig, MeshDepthRenderer, PoseRBPF
from rbpf.frame import Frame
from rbpf.rotations import EulerGrid

STAGES = ("crop", "encode", "match", "likelihood", "blur", "resample", "estimate", "depth_render")


def machine() -> dict:
    """CPU model, cores, torch version and threads."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def _frames(n: int, with_depth: bool) -> list[Frame]:
    rng = np.random.default_rng(0)
    K = Intrinsics(1066.8, 1067.5, 313.0, 241.3, 640, 480)
    depth = np.full((480, 640), 0.8, np.float32) if with_depth else None
    return [Frame((rng.random((480, 640, 3)) * 255).astype(np.uint8), K, depth) for _ in range(n)]


def run_one(encoder, codebook, n: int, variant: str, bf16: bool, frames: list[Frame], device: str,
            depth_renderer=None) -> dict:
    """Track ``frames`` (the first initialises, the second warms up); mean stage times of the rest."""
    cfg = FilterConfig(variant=variant, num_particles=n, device=device, bf16_encoder=bf16,
                       match_dtype="bfloat16" if bf16 else "float32", lost_threshold=-1.0,
                       init_hypotheses=n, depth_size=64)
    f = PoseRBPF(cfg, encoder, codebook, depth_renderer=depth_renderer)
    box = [270.0, 190.0, 370.0, 290.0]
    f.step(frames[0], box)
    f.step(frames[1])
    totals, walls = {}, []
    for fr in frames[2:]:
        t0 = time.perf_counter()
        est = f.step(fr)
        walls.append(time.perf_counter() - t0)
        for k, v in est.diagnostics["timings"].items():
            totals[k] = totals.get(k, 0.0) + v
    m = len(walls)
    stages = {k: round(totals.get(k, 0.0) / m * 1e3, 1) for k in STAGES if k in totals}
    frame_s = float(np.mean(walls))
    return {"particles": n, "variant": variant, "precision": "bf16" if bf16 else "fp32",
            "stages_ms": stages, "frame_ms": round(frame_s * 1e3, 1), "fps": round(1.0 / frame_s, 2),
            "unique": est.diagnostics["unique"]}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="100 particles, RGB, 3 timed frames")
    p.add_argument("--particles", type=int, nargs="*", default=None)
    p.add_argument("--frames", type=int, default=None, help="timed frames per setting")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default="outputs/bench/filter.json")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    particles = args.particles or ([100] if args.quick else [50, 100, 200, 400])
    timed = args.frames or 3
    variants = ["rgb"] if args.quick else ["rgb", "rgbd"]
    torch.manual_seed(0)
    encoder = AutoEncoder(128, (128, 256, 256, 512), 128).eval()
    grid = EulerGrid(5.0)
    codes = torch.nn.functional.normalize(torch.randn(grid.size, 128), dim=1)
    codebook = Codebook(codes, grid, CanonicalView(128, 288.0, 0.8), "random-benchmark")
    renderer = None
    results = []
    for variant in variants:
        depth_renderer = None
        if variant == "rgbd":
            from rbpf.objects import default_object
            from rbpf.render import Renderer

            renderer = renderer or Renderer(64, 64)
            depth_renderer = MeshDepthRenderer(renderer, default_object())
        frames = _frames(timed + 2, variant == "rgbd")
        for n in particles:
            for bf16 in (False, True):
                r = run_one(encoder, codebook, n, variant, bf16, frames, args.device, depth_renderer)
                results.append(r)
                print(f"{variant:5s} N={n:4d} {r['precision']}: {r['fps']:6.2f} fps  {r['frame_ms']:8.1f} ms/frame  "
                      + "  ".join(f"{k}={v}" for k, v in r["stages_ms"].items()), flush=True)
    report = {"machine": machine(), "grid": grid.to_dict(), "network": "AutoEncoder(128, (128,256,256,512), 128), "
              "random weights (timing only)", "codebook": "random unit codes, 191,808 bins",
              "timed_frames": timed, "results": results}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"machine: {report['machine']}\nwrote {out}")
    if renderer is not None:
        renderer.close()
    return report


if __name__ == "__main__":
    main()
