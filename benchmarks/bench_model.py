"""Benchmark: PTv3 backbone forward latency and peak memory on CPU (tiny and small presets).

Usage:
    .venv/bin/python benchmarks/bench_model.py [--sizes tiny,small] [--batches 1,16] [--threads 1]
        [--scene-points 12000] [--robot-points 190] [--repeats 3] [--bf16] [--profile] [--gemm-floor]
    (--sizes tiny,small,base for the base preset too; --skip-baseline for the fast path only)

Input: per sample 12000 scene points (unique 1.5 cm voxels on a table-top layout) plus 11 x 190
robot points, predictor dim C (tiny 32, small 128), eval mode, fp32, order shuffling off.
Compared in the same process against a naive path: a Python loop over attention patches (as the
official CPU stand-in for flash-attn varlen does) and the dense 27-neighbour gather formula for
the sparse conv. Prints one JSON object per result; compare the ratios, not the absolute times
(machines here are shared and noisy): wall and process-CPU seconds, min and median. Peak memory
is the whole process's peak RSS during one forward (Linux VmHWM, reset before each call). For the
small and base presets at batch 1 the result also quotes the official implementation's figures
on this machine kind (issue #5: small 1.6-1.75 s, 650 MiB; base 5.6 s, 2.15 GiB; PTv3 only, no
DINOv3 features, 1 thread) and our speedup against them (absolute numbers from another run);
``bench_vs_official.py`` runs the official PTv3 in the same process instead.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch

TINY = {
    "enc_depths": [2, 1, 1, 4, 1], "enc_channels": ["channels", "channels", 64, 64, 128],
    "enc_num_head": [2, 2, 4, 4, 8], "dec_depths": [2, 1, 1, 1],
    "dec_channels": ["channels", "channels", 64, 64], "dec_num_head": [2, 2, 4, 4],
}
CHANNELS = {"tiny": 32, "small": 128, "base": 256}


def make_input(batch: int, n_scene: int, n_robot: int, channels: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    coords, voxels, feats, ids = [], [], [], []
    for b in range(batch):
        # table plane (z = 0) with boxes on it: unique voxels of a 1.5 cm grid
        grid = rng.choice(80 * 80, size=n_scene // 2, replace=False)
        plane = np.stack([grid // 80, grid % 80, np.zeros_like(grid)], 1)
        box = rng.choice(40 * 40 * 30, size=n_scene - n_scene // 2, replace=False)
        objs = np.stack([box // 1200 + 20, (box // 30) % 40 + 20, box % 30 + 1], 1)
        scene = np.unique(np.concatenate([plane, objs]), axis=0)[:n_scene]
        robot = []
        for t in range(11):  # a gripper-sized blob per step, in disjoint voxels (unique voxels)
            r = rng.choice(8 * 8 * 8, size=n_robot, replace=False)
            robot.append(np.stack([r // 64 + 5 + 9 * t, (r // 8) % 8 + 30, r % 8 + 40], 1))
        vox = np.concatenate([scene] + robot)
        voxels.append(vox)
        coords.append((vox + 0.5) * 0.015)
        ids.append(np.full(len(vox), b))
        feats.append(rng.standard_normal((len(vox), channels)))
    f32 = torch.float32
    # the voxels go in as grid_coord: trunc((coord - min) / 0.015) in float32 would merge 178 of
    # the 14090 voxels of a sample (rounding), and duplicate voxels take another conv rule
    return {"coord": torch.tensor(np.concatenate(coords), dtype=f32),
            "grid_coord": torch.tensor(np.concatenate(voxels), dtype=torch.int32),
            "feat": torch.tensor(np.concatenate(feats), dtype=f32),
            "batch": torch.tensor(np.concatenate(ids)), "grid_size": torch.tensor([0.015])}


def build(size: str):
    from pwkit.model._ptv3 import PointTransformerV3, resolve_ptv3_config

    arch = TINY if size == "tiny" else size
    cfg = resolve_ptv3_config(arch, CHANNELS[size], patch_size=256, shuffle_orders=False)
    return PointTransformerV3(**cfg).eval()


def peak_rss_mib() -> float:
    """This process's peak RSS since the last :func:`reset_peak_rss` (VmHWM; ru_maxrss elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def reset_peak_rss() -> None:
    """Reset VmHWM to the current RSS (Linux ``clear_refs`` 5); a no-op elsewhere."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


#: The official implementation on this machine's CPU (issue #5 / FACTS.md): 1 thread, one sample
#: of 12000 scene + 11 x 190 robot points, PTv3 only, eval, fp32: seconds per forward, peak RSS.
REFERENCE = {"small": {"seconds": (1.6, 1.75), "peak_rss_mib": 650.0},
             "base": {"seconds": (5.6, 5.6), "peak_rss_mib": 2.15 * 1024}}


def timed(fn) -> tuple[float, float, float]:
    """(wall s, process CPU s, peak RSS MiB) of one call."""
    reset_peak_rss()
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0, peak_rss_mib()


def _gemm_shape(name: str, shapes: list) -> tuple[int, int, int]:
    """(M, K, N) of a profiled GEMM op from its recorded input shapes."""
    if name == "aten::mm":
        (m, k), (_, n) = shapes[0], shapes[1]
    elif name == "aten::addmm":  # (bias, a, b)
        (m, k), (_, n) = shapes[1], shapes[2]
    else:  # mkldnn::_linear_pointwise: (x, W, bias, ...) or the binary form (x, other, W, bias, ...)
        m, k = shapes[0]
        n = (shapes[1] if len(shapes[2]) == 1 else shapes[2])[0]
    return int(m), int(k), int(n)


def gemm_floor(run) -> dict:
    """Every GEMM of one ``run()`` (mm, addmm, fused oneDNN linears), replayed alone with its exact
    shape on random inputs: total GFLOP and the best-of-3 seconds (thread CPU time)."""
    import collections

    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        run()
    shapes: collections.Counter = collections.Counter()
    for e in prof.events():
        if e.name in ("aten::mm", "aten::addmm", "mkldnn::_linear_pointwise"):
            shapes[_gemm_shape(e.name, e.input_shapes)] += 1
    seconds = flops = 0.0
    with torch.inference_mode():
        for (m, k, n), count in shapes.items():
            a, b, out = torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)
            torch.mm(a, b, out=out)
            best = float("inf")
            for _ in range(3):
                t0 = time.thread_time()
                for _ in range(count):
                    torch.mm(a, b, out=out)
                best = min(best, time.thread_time() - t0)
            seconds += best
            flops += 2.0 * m * k * n * count
    return {"gemms": sum(shapes.values()), "gflop": round(flops / 1e9, 2), "gemm_only_s": round(seconds, 4),
            "gflops_per_s": round(flops / seconds / 1e9, 1) if seconds else None}


def main(argv: list[str] | None = None) -> None:
    from pwkit.model import runtime_options

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="tiny,small")
    p.add_argument("--batches", default="1,16")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--scene-points", type=int, default=12000)
    p.add_argument("--robot-points", type=int, default=190)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-baseline", action="store_true")
    p.add_argument("--bf16", action="store_true", help="also time bf16 autocast against fp32 (not parity)")
    p.add_argument("--profile", action="store_true", help="print a torch.profiler table per run")
    p.add_argument("--gemm-floor", action="store_true",
                   help="also replay the forward's GEMMs alone (exact shapes): the time no fp32 implementation "
                        "doing these FLOPs with this BLAS can beat")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    for size in args.sizes.split(","):
        model = build(size)
        for batch in (int(b) for b in args.batches.split(",")):
            data = make_input(batch, args.scene_points, args.robot_points, CHANNELS[size])

            def run(model=model, data=data):
                with torch.inference_mode():
                    return model(data).feat

            def run_naive(run=run):
                with runtime_options.override(reference_attention=True, reference_conv=True):
                    return run()

            out = run()  # warm-up
            ref_out = None if args.skip_baseline else run_naive()
            fast, naive = [], []
            for _ in range(args.repeats):  # interleaved, so load changes hit both paths alike
                fast.append(timed(run))
                if not args.skip_baseline:
                    naive.append(timed(run_naive))
            wall = [t[0] for t in fast]
            cpu = [t[1] for t in fast]
            med = float(np.median(wall))
            result = {"bench": "ptv3_forward_cpu", "size": size, "batch": batch, "threads": args.threads,
                      "points": int(data["coord"].shape[0]), "median_s": round(med, 4),
                      "min_s": round(min(wall), 4), "cpu_median_s": round(float(np.median(cpu)), 4),
                      "cpu_min_s": round(min(cpu), 4), "per_sample_min_s": round(min(wall) / batch, 4),
                      "peak_rss_mib": round(max(t[2] for t in fast), 1)}
            if not args.skip_baseline:
                bwall = [t[0] for t in naive]
                bmed = float(np.median(bwall))
                result.update(baseline="naive: per-patch loop attention, dense 27-neighbour gather conv",
                              baseline_median_s=round(bmed, 4), baseline_min_s=round(min(bwall), 4),
                              baseline_peak_rss_mib=round(max(t[2] for t in naive), 1),
                              speedup=round(bmed / med, 2), speedup_min=round(min(bwall) / min(wall), 2),
                              max_abs_diff_vs_baseline=float((out - ref_out).abs().max()))
            ref = REFERENCE.get(size)
            if ref is not None and batch == 1 and args.threads == 1 and args.scene_points == 12000 \
                    and args.robot_points == 190:
                lo, hi = ref["seconds"]
                result.update(reference_s=[lo, hi], reference_peak_rss_mib=ref["peak_rss_mib"],
                              speedup_vs_reference=[round(lo / min(wall), 2), round(hi / min(wall), 2)],
                              reference_note="official implementation, measured on this machine kind "
                                             "at another time (absolute, not same-process)")
            print(json.dumps(result), flush=True)
            if args.bf16:
                def run_bf16(run=run):
                    with torch.autocast("cpu", dtype=torch.bfloat16):
                        return run()

                out16 = run_bf16()
                t32, t16 = [], []
                for _ in range(args.repeats):
                    t32.append(timed(run)[0])
                    t16.append(timed(run_bf16)[0])
                print(json.dumps({"bench": "ptv3_forward_cpu_bf16_autocast", "size": size, "batch": batch,
                                  "threads": args.threads, "median_s": round(float(np.median(t16)), 4),
                                  "fp32_median_s": round(float(np.median(t32)), 4),
                                  "speedup_vs_fp32": round(float(np.median(t32) / np.median(t16)), 2),
                                  "max_abs_diff_vs_fp32": float((out16.float() - out).abs().max()),
                                  "max_abs_fp32": float(out.abs().max())}), flush=True)
            if args.gemm_floor:
                print(json.dumps({"bench": "ptv3_gemm_floor_cpu", "size": size, "batch": batch,
                                  "threads": args.threads, **gemm_floor(run)}), flush=True)
            if args.profile:
                from torch.profiler import ProfilerActivity, profile

                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    run()
                print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))


if __name__ == "__main__":
    main()
