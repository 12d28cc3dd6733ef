"""Frame-rate benchmark of the particle filter: ``python -m rbpf.benchmark [--quick]``.

Times every stage (crop, encode, match, likelihood, blur, resample, estimate, depth render) and the frame
rate for 50/100/200/400 particles, RGB and RGB-D, fp32 vs bf16 (bf16 only on a device that computes it
natively: :mod:`rbpf.precision`), at the full 5° grid and the full 128²
auto-encoder, plus the ``cpu`` preset's network and grid (:data:`CPU_PRESET_NETWORK`, 10° grid) at 100
particles, and the encoder's floor (the encoder alone on N RoIs, in TFLOP/s, next to a GEMM of the same
precision on the same machine). Weights and codebook are random (timing only: costs do not depend on the values, except that
random weights keep nearly all particles distinct after resampling and their distributions nonzero at most
azimuths, the worst case for the blur). The blur is therefore also timed on its own, as the filter calls it,
for N distributions dense at random (that worst case, ``blur_dense_ms``) and N distributions of realistic
support (each zero beyond 30° of its mode, modes within 10° of one rotation, as after a few frames of
tracking, when far bins have underflowed to 0: ``blur_sparse_ms``; 60°: ``blur_sparse_60_ms``). The RGB-D
depth render is timed on its own too (``depth_render``: N RoIs of 64², one pyrender call each — the old path —
vs one batched atlas draw, for the default object and, when ``../shared/assets`` holds it, the 15.7k-face
banana), and the RGB-D frame is also run with the old per-RoI render (setting ``full-loop``). The RGB frame
at full settings is also timed from distributions of realistic support (setting ``full-30°``: each timed frame
starts from 30°-support distributions, as a few frames into tracking, where the blur runs windowed). Writes
``outputs/bench/filter.json`` with a description of the machine and prints a markdown table.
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
from torch import Tensor, nn

from rbpf.autoencoder import AutoEncoder
from rbpf.camera import Intrinsics
from rbpf.codebook import CanonicalView, Codebook
from rbpf.filter import FilterConfig, FusedEncoder, MeshDepthRenderer, PoseRBPF, rotation_blur_operators, \
    rotation_prior_blur
from rbpf.frame import Frame
from rbpf.io import write_json
from rbpf.precision import compute_dtype, native_bf16
from rbpf.rotations import EulerGrid, euler_to_matrix
from rbpf.tracking import STAGES

#: The ``cpu`` preset's network and codebook grid (conf/preset/train/cpu.yaml; tests/test_config_consistency.py
#: keeps them equal), timed with random weights beside the full settings.
CPU_PRESET_NETWORK = {"input_size": 64, "channels": (32, 64, 64, 128), "code_dim": 128}
CPU_PRESET_GRID_DEG = 10.0


def machine() -> dict:
    """CPU model, cores, torch version and threads."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "threads": torch.get_num_threads(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "native_bf16": native_bf16("cpu"),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def _frames(n: int, with_depth: bool) -> list[Frame]:
    rng = np.random.default_rng(0)
    K = Intrinsics(1066.8, 1067.5, 313.0, 241.3, 640, 480)
    depth = np.full((480, 640), 0.8, np.float32) if with_depth else None
    return [Frame((rng.random((480, 640, 3)) * 255).astype(np.uint8), K, depth) for _ in range(n)]


def depth_render_timing(renderer, model, n: int, size: int = 64, repeats: int = 5, seed: int = 0) -> dict:
    """Depth of ``n`` particle-like RoIs (random rotations at 0.6–1.0 m, RoI boxes 0.7–1.3× the object's
    projected size, ``size`` ² pixels) rendered the old way (one ``Renderer.render`` per RoI) and the new way
    (one :meth:`rbpf.render.Renderer.render_depth_batch` draw), interleaved; median and minimum ms of each."""
    from rbpf.render import view_poses

    rng = np.random.default_rng(seed)
    K = Intrinsics(1066.8, 1067.5, 313.0, 241.3, 640, 480)
    T = view_poses(model, n, Intrinsics(76.8, 76.8, 31.5, 31.5, 64, 64), seed=seed + 1)
    T[:, :2, 3] += rng.normal(0, 0.02, (n, 2))
    T[:, 2, 3] = rng.uniform(0.6, 1.0, n)
    intrinsics = []
    for t in T[:, :3, 3]:
        u, v = K.fx * t[0] / t[2] + K.cx, K.fy * t[1] / t[2] + K.cy
        side = K.fx * model.diameter / t[2] * rng.uniform(0.7, 1.3)
        intrinsics.append(K.crop([u - side / 2, v - side / 2, u + side / 2, v + side / 2], size))
    loop = MeshDepthRenderer(renderer, model, batched=False)
    batched = MeshDepthRenderer(renderer, model)
    R, t = torch.from_numpy(T[:, :3, :3]), torch.from_numpy(T[:, :3, 3])
    old, new = [], []
    for fn in (loop, batched):
        fn(R, t, intrinsics)  # warm-up (mesh upload, framebuffer)
    for _ in range(repeats):
        for fn, times in ((loop, old), (batched, new)):
            t0 = time.perf_counter()
            fn(R, t, intrinsics)
            times.append(time.perf_counter() - t0)
    return {"object": model.name, "faces": int(len(model.mesh.faces)), "rois": n, "size": size,
            "old_per_roi_ms": round(float(np.median(old)) * 1e3, 1), "new_batched_ms": round(float(np.median(new)) * 1e3, 1),
            "old_min_ms": round(min(old) * 1e3, 1), "new_min_ms": round(min(new) * 1e3, 1),
            "speedup": round(float(np.median(old) / np.median(new)), 2)}


def run_one(encoder, codebook, n: int, variant: str, bf16: bool, frames: list[Frame], device: str,
            depth_renderer=None, setting: str = "full", support_deg: float | None = None) -> dict:
    """Track ``frames`` (the first initialises, the second warms up); median stage times of the rest. With
    ``support_deg``, each timed frame starts from distributions of realistic support
    (:func:`sparse_distributions` of that radius) instead of the near-dense ones random weights leave."""
    cfg = FilterConfig(variant=variant, num_particles=n, device=device, bf16_encoder=bf16,
                       match_dtype="bfloat16" if bf16 else "float32", lost_threshold=-1.0,
                       init_hypotheses=n, depth_size=64)
    f = PoseRBPF(cfg, encoder, codebook, depth_renderer=depth_renderer)
    box = [270.0, 190.0, 370.0, 290.0]
    f.step(frames[0], box)
    f.step(frames[1])
    stage_runs, walls = {}, []
    sparse = None if support_deg is None else sparse_distributions(codebook.grid, n, support_deg).to(device)
    for fr in frames[2:]:
        if sparse is not None:
            st = f.state
            st.distributions[: st.num_unique].copy_(sparse[: st.num_unique])
        t0 = time.perf_counter()
        est = f.step(fr)
        walls.append(time.perf_counter() - t0)
        for k, v in est.diagnostics["timings"].items():
            stage_runs.setdefault(k, []).append(v)
    stages = {k: round(float(np.median(stage_runs[k])) * 1e3, 1) for k in STAGES if k in stage_runs}
    frame_s = float(np.median(walls))
    return {"setting": setting, "particles": n, "variant": variant,
            "precision": "bf16" if f.encoder_dtype == torch.bfloat16 else "fp32",
            "stages_ms": stages, "frame_ms": round(frame_s * 1e3, 1), "fps": round(1.0 / frame_s, 2),
            "unique": est.diagnostics["unique"]}


def _median_s(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def sparse_distributions(grid: EulerGrid, n: int, radius_deg: float = 30.0, spread_deg: float = 10.0,
                         seed: int = 0) -> Tensor:
    """``n`` distributions of realistic support: a Gaussian bump (σ = radius / 3) around each mode, exactly zero
    beyond ``radius_deg`` (geodesic), the modes within ``spread_deg`` per Euler angle of one rotation (azimuth
    40°, elevation 20°, in-plane 100°).

    Shape: → (n, M) float32
    """
    g = torch.Generator().manual_seed(seed)
    centre = torch.tensor([40.0, 20.0, 100.0], dtype=torch.float64)
    offsets = (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * spread_deg
    modes = euler_to_matrix(torch.deg2rad(centre + offsets)).reshape(n, 9)
    bins = grid.matrices(torch.float64).reshape(-1, 9)
    out = torch.empty(n, grid.size)
    for i in range(0, n, 32):  # geodesic angle to each mode, from the trace of the relative rotation
        angle = torch.rad2deg(torch.acos(((modes[i:i + 32] @ bins.T - 1) / 2).clamp(-1, 1)))
        bump = torch.exp(-0.5 * (3 * angle / radius_deg) ** 2) * (angle <= radius_deg)
        out[i:i + 32] = bump / bump.sum(1, keepdim=True)
    return out


def blur_timing(grid: EulerGrid, n: int, sigma_deg: float = 5.0, device: str = "cpu", repeats: int = 5) -> dict:
    """The rotation blur alone, with the filter's ``out`` and ``workspace`` buffers: median ms on ``n``
    distributions dense at random (the worst case) and on ``n`` of realistic support
    (:func:`sparse_distributions` of radius 30°, and a wider 60°), with the share of exact zeros of those."""
    ops = rotation_blur_operators(grid, sigma_deg, device=device)
    out = torch.empty(n + 1, grid.size, device=device)
    workspace = torch.empty((n + 1) * grid.size, device=device)

    def ms(x: Tensor) -> float:
        def blur():
            rotation_prior_blur(x, ops, out=out[:n], workspace=workspace)
            if x.is_cuda:
                torch.cuda.synchronize()
        return round(_median_s(blur, repeats) * 1e3, 1)

    report = {"distributions": n, "sigma_deg": sigma_deg,
              "blur_dense_ms": ms(torch.rand(n, grid.size, generator=torch.Generator().manual_seed(1)).to(device))}
    for radius, key in ((30.0, "sparse"), (60.0, "sparse_60")):
        x = sparse_distributions(grid, n, radius)
        report[f"blur_{key}_ms"] = ms(x.to(device))
        report[f"{key}_zero_share"] = round(float((x == 0).float().mean()), 3)
    return report


def _rss_mb(field: str = "VmRSS") -> float:
    """Resident memory of this process (MB), from /proc (0 where unavailable); ``VmHWM``: its high-water mark."""
    try:
        with open("/proc/self/status") as fh:
            return next(int(line.split()[1]) for line in fh if line.startswith(field)) / 1024.0
    except (OSError, StopIteration):
        return 0.0


def _reset_peak_rss() -> bool:
    """Reset the kernel's high-water mark of this process's resident memory to its current value (Linux)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def memory_profile(encoder, codebook, n: int, frames: list[Frame], total: int, device: str = "cpu",
                   every: int = 100) -> dict:
    """Resident memory of a filter of ``n`` particles tracking ``total`` frames (``frames`` cycled; the first
    initialises): the peak above what the process held before the filter was built (model and codebook, in
    the layout the matmul reads, included there) — as sampled after each frame, and as the kernel's high-water
    mark, which also holds the transients within a frame (encoder activations, crops) — and the growth from
    the first sample (after ``every`` frames, allocator warm) to the end.
    """
    cfg = FilterConfig(num_particles=n, device=device, lost_threshold=-1.0, init_hypotheses=n)
    # the codebook in the matmul's layout and dtype is part of the model (the filter casts it once, cached)
    codebook.codes_as(compute_dtype(cfg.match_dtype == "bfloat16", device), device)
    before = _rss_mb()
    hwm = _reset_peak_rss()
    f = PoseRBPF(cfg, encoder, codebook)
    f.step(frames[0], [270.0, 190.0, 370.0, 290.0])
    samples, peak = [], 0.0
    for i in range(1, total):
        f.step(frames[i % len(frames)])
        rss = _rss_mb()
        peak = max(peak, rss)
        if i % every == 0 or i == total - 1:
            samples.append((i, round(rss, 1)))
    first, last = samples[0][1], samples[-1][1]
    return {"particles": n, "bins": codebook.grid.size, "frames": total, "rss_before_filter_mb": round(before, 1),
            "peak_above_model_mb": round(peak - before, 1),
            "high_water_above_model_mb": round(_rss_mb("VmHWM") - before, 1) if hwm else None, "growth_pct": round(100.0 * (last - first) / first, 2),
            "samples": samples}


def encoder_floor(encoder: nn.Module, n: int, repeats: int = 3) -> dict:
    """The encoder alone on ``n`` RoIs (eager autocast vs :class:`FusedEncoder`), in ms and TFLOP/s, next to
    a 4096³ GEMM (the machine's practical matrix-multiply ceiling, measured just before) — in bf16 where the CPU
    computes it natively, else in float32 (:func:`rbpf.precision.compute_dtype`)."""
    s = encoder.input_size
    flops, side, c_in = 0.0, s, 3
    for conv in (m for m in encoder.encoder_conv if isinstance(m, nn.Conv2d)):
        side //= 2
        flops += 2.0 * side * side * conv.out_channels * c_in * conv.kernel_size[0] * conv.kernel_size[1]
        c_in = conv.out_channels
    flops = n * (flops + 2.0 * encoder.encoder_fc.in_features * encoder.encoder_fc.out_features)
    dtype = compute_dtype(True, "cpu")
    a = torch.randn(4096, 4096).to(dtype)
    gemm = _median_s(lambda: a @ a, repeats)
    x = torch.rand(n, 3, s, s)
    fused = FusedEncoder(encoder.to(memory_format=torch.channels_last), dtype, n)

    def autocast():
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            encoder.encode(x.contiguous(memory_format=torch.channels_last))

    eager, fast = _median_s(autocast, repeats), _median_s(lambda: fused(x), repeats)
    return {"rois": n, "dtype": "bf16" if dtype == torch.bfloat16 else "fp32", "gflop": round(flops / 1e9, 1),
            "autocast_ms": round(eager * 1e3, 1), "fused_ms": round(fast * 1e3, 1),
            "fused_tflops": round(flops / fast / 1e12, 3), "gemm_4096_tflops": round(2 * 4096**3 / gemm / 1e12, 3)}


def markdown(report: dict) -> str:
    """The results as a markdown table (per-stage ms, frame ms, fps) with the machine and encoder floor."""
    m, fl = report["machine"], report.get("encoder_floor")
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']}, {m['threads']} threads"
             + (f", CUDA {m['cuda']}" if m["cuda"] else "")]
    if fl:
        dtype = fl.get("dtype", "bf16")
        lines.append(f"encoder floor ({fl['rois']} RoIs, {fl['gflop']} GFLOP, {dtype}): autocast "
                     f"{fl['autocast_ms']} ms, fused {fl['fused_ms']} ms = {fl['fused_tflops']} TFLOP/s ({dtype} GEMM "
                     f"on this machine: {fl.get('gemm_4096_tflops', fl.get('gemm_4096_bf16_tflops'))} TFLOP/s)")
    head = ["setting", "variant", "N", "precision"] + list(STAGES) + ["frame ms", "fps"]
    lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in report["results"]:
        cells = [r["setting"], r["variant"], str(r["particles"]), r["precision"]]
        cells += [str(r["stages_ms"].get(k, "")) for k in STAGES] + [str(r["frame_ms"]), str(r["fps"])]
        lines.append("| " + " | ".join(cells) + " |")
    if report.get("blur"):
        lines += ["", "| blur alone: distributions | dense at random ms | 30° support ms (zeros) | "
                  "60° support ms (zeros) |", "|---|---|---|---|"]
        lines += [f"| {b['distributions']} | {b['blur_dense_ms']} | {b['blur_sparse_ms']} "
                  f"({100 * b['sparse_zero_share']:.1f} %) | {b['blur_sparse_60_ms']} "
                  f"({100 * b['sparse_60_zero_share']:.1f} %) |" for b in report["blur"]]
    if report.get("depth_render"):
        lines += ["", "| depth render alone: object (faces) | RoIs | old: one pyrender call per RoI, ms | "
                  "new: one batched draw, ms | speedup |", "|---|---|---|---|---|"]
        lines += [f"| {d['object']} ({d['faces']}) | {d['rois']} | {d['old_per_roi_ms']} | {d['new_batched_ms']} | "
                  f"{d['speedup']}× |" for d in report["depth_render"]]
    if report.get("memory"):
        lines += ["", "| memory run | particles × bins | frames | peak above model MB (after frames) | "
                  "high-water mark above model MB | growth % |", "|---|---|---|---|---|---|"]
        lines += [f"| {k} | {v['particles']} × {v['bins']} | {v['frames']} | {v['peak_above_model_mb']} | "
                  f"{v.get('high_water_above_model_mb', '')} | {v['growth_pct']} |" for k, v in report["memory"].items()]
    return "\n".join(lines)


def merge_report(report: dict, out: Path, keep: tuple[str, ...]) -> dict:
    """``report`` with the entries ``keep`` taken from the report already at ``out`` (a partial run replaces
    only what it measured; a missing or unreadable file keeps nothing)."""
    if not keep or not out.is_file():
        return report
    try:
        old = json.loads(out.read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"{out}: cannot read the report to update ({e}); pass another --out") from None
    return {**report, **{k: old[k] for k in keep if k in old}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="100 particles, RGB, 3 timed frames")
    p.add_argument("--particles", type=int, nargs="*", default=None)
    p.add_argument("--frames", type=int, default=None, help="timed frames per setting")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default="outputs/bench/filter.json")
    p.add_argument("--memory-frames", type=int, default=2000, help="frames of the memory-flatness run")
    p.add_argument("--memory-only", action="store_true",
                   help="only the memory runs: they replace the memory figures of an existing --out, the rest is kept")
    p.add_argument("--no-memory", action="store_true",
                   help="skip the memory runs: an existing --out keeps its memory figures")
    args = p.parse_args(argv)
    if args.memory_only and args.no_memory:
        p.error("--memory-only and --no-memory exclude each other")
    if args.threads:
        torch.set_num_threads(args.threads)
    particles = args.particles or ([100] if args.quick else [50, 100, 200, 400])
    timed = args.frames or 3
    variants = ["rgb"] if args.quick else ["rgb", "rgbd"]
    # fp32 and bf16 where the device computes bf16 natively; elsewhere a bf16 run would be fp32 again
    precisions = (False, True) if native_bf16(args.device) else (False,)
    torch.manual_seed(0)
    encoder = AutoEncoder(128, (128, 256, 256, 512), 128).eval()
    grid = EulerGrid(5.0)
    codes = torch.nn.functional.normalize(torch.randn(grid.size, 128), dim=1)
    view = CanonicalView(128, 288.0, 0.8)  # an object whose diameter fills 0.8 of the side, as the presets train
    codebook = Codebook(codes, grid, view, "random-benchmark", {"diameter": view.diameter(0.8)})
    floor = encoder_floor(encoder, 100) if args.device == "cpu" and not args.memory_only else None
    renderer = None
    results = []

    def record(r: dict) -> None:
        results.append(r)
        print(f"{r['setting']:4s} {r['variant']:5s} N={r['particles']:4d} {r['precision']}: {r['fps']:6.2f} fps  "
              f"{r['frame_ms']:8.1f} ms/frame  " + "  ".join(f"{k}={v}" for k, v in r["stages_ms"].items()), flush=True)

    small = AutoEncoder(**CPU_PRESET_NETWORK).eval()
    coarse = EulerGrid(CPU_PRESET_GRID_DEG)
    small_view = CanonicalView(64, 144.0, 0.8)
    small_book = Codebook(torch.nn.functional.normalize(torch.randn(coarse.size, 128), dim=1), coarse, small_view,
                          "random-benchmark-cpu", {"diameter": small_view.diameter(0.8)})
    memory = {} if args.no_memory else {
        # the paper's state: 200 particles × 191,808 bins (a few frames: the buffers are allocated at once)
        "full_200": memory_profile(encoder, codebook, 200, _frames(4, False), 12 if args.quick else 30,
                                   args.device, every=5),
        # flatness over a long run, at the cpu preset's sizes (2,000 frames take minutes, not hours)
        "long_cpu_preset": memory_profile(small, small_book, 100, _frames(4, False),
                                          200 if args.quick else args.memory_frames, args.device),
    }
    for name, m in memory.items():
        print(f"memory {name}: {m['particles']} particles × {m['bins']} bins, {m['frames']} frames: peak "
              f"{m['peak_above_model_mb']} MB above the model, growth {m['growth_pct']} %", flush=True)
    if args.memory_only:
        variants, particles = [], []
    depth_render = []
    for variant in variants:
        depth_renderer = None
        if variant == "rgbd":
            from rbpf.objects import REPO_ROOT, ObjectModel, default_object
            from rbpf.render import Renderer

            renderer = renderer or Renderer(64, 64)
            depth_renderer = MeshDepthRenderer(renderer, default_object())
            models = [default_object()]
            banana = REPO_ROOT.parent / "shared/assets/ycb_models/011_banana/textured_simple_reoriented.obj"
            if banana.is_file():
                models.append(ObjectModel.load(banana))
            for model in models:
                for n in particles:
                    depth_render.append(depth_render_timing(renderer, model, n))
                    d = depth_render[-1]
                    print(f"depth render {d['object']} ({d['faces']} faces), {n} RoIs: old {d['old_per_roi_ms']} ms, "
                          f"new {d['new_batched_ms']} ms ({d['speedup']}x)", flush=True)
        frames = _frames(timed + 2, variant == "rgbd")
        for n in particles:
            for bf16 in precisions:
                record(run_one(encoder, codebook, n, variant, bf16, frames, args.device, depth_renderer))
            if variant == "rgbd":  # the same frame with the old per-RoI depth render, for comparison
                record(run_one(encoder, codebook, n, variant, True, frames, args.device,
                               MeshDepthRenderer(renderer, default_object(), batched=False), setting="full-loop"))
    # the cpu preset: its 64² network, 10° grid
    frames = _frames(timed + 2, False)
    for bf16 in precisions if not args.memory_only else ():
        record(run_one(small, small_book, 100, "rgb", bf16, frames, args.device, setting="cpu"))
    # the full settings again with distributions of realistic support (30° around their modes, as a few frames
    # into tracking): what the support-windowed blur saves in a frame
    frames = _frames(timed + 2, False)
    for n in particles:
        record(run_one(encoder, codebook, n, "rgb", True, frames, args.device, setting="full-30°", support_deg=30.0))
    blur = [blur_timing(grid, n, device=args.device) for n in particles]
    for b in blur:
        print(f"blur alone, {b['distributions']} distributions: dense {b['blur_dense_ms']} ms, 30° support "
              f"{b['blur_sparse_ms']} ms, 60° support {b['blur_sparse_60_ms']} ms", flush=True)
    report = {"machine": machine(), "grid": grid.to_dict(), "network": "AutoEncoder(128, (128,256,256,512), 128), "
              "random weights (timing only)", "codebook": "random unit codes, 191,808 bins",
              "cpu_preset": f"AutoEncoder(**{CPU_PRESET_NETWORK}), random weights, {coarse.size:,}-bin grid "
                            f"({CPU_PRESET_GRID_DEG:g}°)",
              "timed_frames": timed, "encoder_floor": floor, "results": results, "blur": blur,
              "depth_render": depth_render, "memory": memory,
              "note": "timed on a shared machine (other jobs running): figures vary by tens of percent run to run"}
    out = Path(args.out)
    report = merge_report(report, out, keep=("memory",) if args.no_memory else
                     ("encoder_floor", "results", "blur", "depth_render") if args.memory_only else ())
    report["markdown"] = markdown(report)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, report)
    print(report["markdown"] + f"\nwrote {out}")
    if renderer is not None:
        renderer.close()
    return report


if __name__ == "__main__":
    main()
