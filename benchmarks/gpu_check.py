"""GPU check (issue #22): parity, forward latency, MPPI plan time and training throughput on CUDA.

Usage:
    python benchmarks/gpu_check.py --out OUT [--golden PATH] [--data PATH]
        [--sections parity,latency,plan,train] [--large-source file|random] [--time-limit 470]
    python benchmarks/gpu_check.py --cpu-smoke --out OUT    (tiny sizes on the CPU; run in CI)

Writes ``OUT/gpu_check.json`` (rewritten after every section, so a run cut short keeps what it
measured) and ``OUT/gpu_check.md`` (the same table as Markdown, for the README), and prints a
short table. Installs nothing: it needs what ``make setup`` installs (parity and latency need only
torch and numpy; plan and train also the robot stack) plus, optionally, the ``cuda`` extra.

Sections (each guarded on its own: one failure leaves the others and records its error string;
each has a time budget and skips what no longer fits, so the whole run stays under 8 minutes):

- ``parity``: the tiny PTv3, DINOv3 and full PointWorld models of the golden fixtures
  (``--golden``, default ``$PWKIT_GOLDEN``, ``../shared/golden``, then ``./shared/golden``) on the
  device, fp32 (TF32 off) and bf16 autocast, with the PyTorch sparse conv and with spconv when it
  imports: max abs difference to the official outputs (fp32 must stay below 1e-4). Without the
  fixtures every row says "skipped: golden not found".
- ``latency``: one forward of the small, base and large presets (random weights; large written
  to a released-format ``model-best.pt`` checked against ``manifests/large-droid+behavior.json``
  and loaded back through ``pwkit.model._checkpoint``), batch 1, 12000 scene + 11 x 190 robot
  points, two 320x180 cameras, fp32 and bf16 autocast: the full forward (DINOv3 featurizer +
  PTv3) and the dynamics forward with the scene encoding given (what MPPI repeats). CUDA events,
  warm-up excluded, median and min; peak GPU memory (``torch.cuda.max_memory_allocated``).
- ``plan``: MPPI at the paper's size (256 samples x 20 iterations, horizon 30 = 3 chunks of 10)
  with the small preset (random weights) on the first test scene of the sample shards: wall
  seconds per plan, bf16 then fp32 (a 1-iteration plan first estimates whether it fits).
- ``train``: 20 training steps of the small preset on the sample shards (``--data``, default
  data/samples/wds; prepared once, cached), bf16 autocast on CUDA: samples per second.

``--cpu-smoke`` runs the same code with tiny sizes on the CPU (tiny preset, ~2000 points, 2 x 2
MPPI, 2 training steps) in well under a minute; every row then says device "cpu". Timings there
use ``time.perf_counter`` and peak memory is the process's peak RSS.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pwkit.utils import atomic_write_json, atomic_write_text

REPO = Path(__file__).resolve().parents[1]
SCHEMA = "pwkit-gpu-check/1"
SECTIONS = ("parity", "latency", "plan", "train")
PARITY_TOL = 1e-4
LARGE_MANIFEST = "large-droid+behavior"


@dataclass(frozen=True)
class Profile:
    """Sizes and time budgets of one mode."""

    name: str
    latency_presets: tuple[str, ...]
    file_presets: tuple[str, ...]  # presets whose weights go through a released-format file
    scene_points: int
    robot_points: int
    warmup: int
    repeats: int
    plan_preset: str
    plan_samples: int
    plan_iterations: int
    plan_precisions: tuple[str, ...]
    train_preset: str
    train_steps: int
    train_warmup: int
    train_batch: int | None  # None: the preset's batch size
    train_max_samples: int | None
    budgets: dict = field(default_factory=dict)  # seconds per section
    time_limit_s: float = 470.0


GPU = Profile("gpu", ("small", "base", "large"), ("large",), 12000, 190, 3, 10,
              "small", 256, 20, ("bf16", "fp32"), "small", 20, 2, None, None,
              {"parity": 50, "latency": 190, "plan": 110, "train": 80}, 470.0)
CPU_SMOKE = Profile("cpu-smoke", ("tiny",), ("tiny",), 2000, 64, 1, 2,
                    "tiny", 2, 2, ("fp32",), "tiny", 2, 1, 2, 4,
                    {"parity": 40, "latency": 30, "plan": 40, "train": 40}, 170.0)


# ---------------------------------------------------------------------- report
class Report:
    """The JSON document, written atomically to OUT/gpu_check.json after every change of note."""

    def __init__(self, out: Path, doc: dict):
        self.out = out
        self.doc = doc
        self.lock = threading.Lock()

    def write(self) -> None:
        with self.lock:
            self.out.mkdir(parents=True, exist_ok=True)
            atomic_write_json(self.out / "gpu_check.json", _clean(self.doc), indent=2)


def _clean(x):
    """JSON-safe copy: non-finite floats become None, tuples lists, other objects strings."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, (bool, int, str)):
        return x
    return str(x)


def log(msg: str) -> None:
    print(f"[gpu_check {time.strftime('%H:%M:%S')}] {msg}", flush=True)


class Context:
    """What every section gets: device, profile, paths, deadlines, the report."""

    def __init__(self, args, profile: Profile, device, report: Report, t_start: float):
        self.args = args
        self.profile = profile
        self.device = device
        self.report = report
        self.t_start = t_start
        self.hard_deadline = t_start + args.time_limit - 10.0  # leave room to write the report
        self.golden, self.golden_tried = find_golden(args.golden)
        self.data = Path(args.data)
        self.deadline = self.hard_deadline

    @property
    def cuda(self) -> bool:
        return self.device.type == "cuda"

    def left(self) -> float:
        return self.deadline - time.perf_counter()


def find_golden(explicit: str | None) -> tuple[Path | None, list[str]]:
    """The golden fixtures folder: --golden, else $PWKIT_GOLDEN, ../shared/golden, ./shared/golden."""
    if explicit:
        cands = [Path(explicit)]
    else:
        cands = ([Path(os.environ["PWKIT_GOLDEN"])] if os.environ.get("PWKIT_GOLDEN") else []) + [
            REPO.parent / "shared" / "golden", REPO / "shared" / "golden"]
    for c in cands:
        if c.is_dir():
            return c, [str(c)]
    return None, [str(c) for c in cands]


def sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def free_memory(device) -> None:
    import torch

    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()


def _peak_rss_mib() -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def reset_peak(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    else:
        with contextlib.suppress(OSError):
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")  # resets VmHWM to the current RSS (Linux)


def peak_mib(device) -> float | None:
    import torch

    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return _peak_rss_mib()


def time_ms(fn, device, *, warmup: int, repeats: int) -> list[float]:
    """Milliseconds of each of ``repeats`` calls after ``warmup`` untimed ones (CUDA events on a GPU)."""
    import torch

    for _ in range(warmup):
        fn()
    sync(device)
    out = []
    for _ in range(repeats):
        if device.type == "cuda":
            a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            a.record()
            fn()
            b.record()
            b.synchronize()
            out.append(float(a.elapsed_time(b)))
        else:
            t0 = time.perf_counter()
            fn()
            out.append((time.perf_counter() - t0) * 1e3)
    return out


def autocast(device, precision: str):
    import torch

    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


@contextlib.contextmanager
def strict_fp32():
    """fp32 without TF32 (parity), restored afterwards."""
    import torch

    old = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32,
           torch.get_float32_matmul_precision())
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    torch.set_float32_matmul_precision("highest")
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old[:2]
        torch.set_float32_matmul_precision(old[2])


def to_device(batch: dict, device) -> dict:
    import torch

    return {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _err(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".strip().splitlines()[0][:400]


# ---------------------------------------------------------------------- env
def section_env(ctx: Context) -> dict:
    import numpy as np
    import torch

    import pwkit

    env = {"python": platform.python_version(), "platform": platform.platform(), "torch": torch.__version__,
           "torch_cuda": torch.version.cuda, "cuda_available": torch.cuda.is_available(),
           "numpy": np.__version__, "pwkit": pwkit.__version__, "cpu_count": os.cpu_count(),
           "torch_threads": torch.get_num_threads(), "device": str(ctx.device),
           "conv_backend_env": os.environ.get("PWKIT_CONV_BACKEND", "auto"),
           "golden": str(ctx.golden) if ctx.golden else None, "golden_tried": ctx.golden_tried,
           "data": str(ctx.data)}
    if ctx.cuda:
        p = torch.cuda.get_device_properties(ctx.device)
        env.update(device_name=p.name, capability=f"{p.major}.{p.minor}", multiprocessors=p.multi_processor_count,
                   gpu_memory_gib=round(p.total_memory / 2**30, 1), cudnn=torch.backends.cudnn.version())
    else:
        env.update(device_name=platform.processor() or platform.machine())
    for mod in ("spconv", "cumm", "flash_attn"):
        try:
            m = __import__(mod)
            env[mod] = getattr(m, "__version__", "installed")
        except Exception as e:  # an optional extra: absent or broken is a fact to record
            env[mod] = None if isinstance(e, ModuleNotFoundError) else f"import failed: {_err(e)}"
    try:
        env["git_commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                                           text=True, timeout=10).stdout.strip() or None
    except Exception:
        env["git_commit"] = None
    return env


# ---------------------------------------------------------------------- parity
PARITY_COMPONENTS = ("ptv3", "dinov3", "pointworld")
#: golden file of each component, and the fields of it that the check reads (what --pack-golden keeps)
GOLDEN_FILES = {"ptv3": "ptv3_tiny.pt", "dinov3": "dinov3_tiny.pt", "pointworld": "pointworld_tiny.pt"}


def _parity_case(component: str, golden, device):
    """(model, run(model) -> {name: output}, {name: reference}) of one golden component."""
    import torch

    load = lambda name: torch.load(golden / name, weights_only=True)  # noqa: E731
    if component == "ptv3":
        from pwkit.model._ptv3 import PointTransformerV3

        g = load("ptv3_tiny.pt")
        v = g["variants"]["observability_init"]
        model = PointTransformerV3(**g["config"]).eval()
        model.load_state_dict(v["state_dict"], strict=True)
        inp = to_device(g["input"], device)
        return model.to(device), lambda m: {"output_feat": m(inp).feat}, {"output_feat": v["output_feat"]}
    if component == "dinov3":
        from pwkit.model._dinov3 import DinoVisionTransformer

        g = load("dinov3_tiny.pt")
        model = DinoVisionTransformer(**g["config"]).eval()
        model.load_state_dict(g["state_dict"], strict=True)
        x = g["input"].to(device)
        kw = g["get_intermediate_layers_kwargs"]
        return (model.to(device), lambda m: {"concat_patch_tokens": torch.cat(m.get_intermediate_layers(x, **kw), -1)},
                {"concat_patch_tokens": g["concat_patch_tokens"]})
    if component == "pointworld":
        from pwkit.model._pointworld import PointWorldModel

        pw = load("pointworld_tiny.pt")
        # a --pack-golden file carries the DINOv3 config itself; the full fixtures take it from dinov3_tiny.pt
        dino_config = pw["dinov3_config"] if "dinov3_config" in pw else load("dinov3_tiny.pt")["config"]
        c = pw["config"]
        model = PointWorldModel(
            c["predictor_dim"], c["ptv3_arch"], c["domains"], scene_features_dim=c["scene_features_dim"],
            robot_features_dim=c["robot_features_dim"], ptv3_patch_size=c["ptv3_patch_size"],
            dinov3_config=dino_config, norm_stats=pw["norm_stats_json"], shuffle_orders=False).eval()
        model.load_state_dict(pw["state_dict"], strict=True)
        batch = to_device(pw["batch"], device)
        return model.to(device), lambda m: m(batch, training=False), dict(pw["outputs"])
    raise ValueError(f"unknown parity component {component!r}")


def _max_diff(out: dict, ref: dict) -> tuple[float, float, str, dict]:
    """(max abs diff over the reference's outputs, max |reference|, worst output name, per output)."""
    worst, name, scale, each = -1.0, "", 0.0, {}
    for k, r in ref.items():
        a = out[k].detach().float().cpu().double()
        r = r.double()
        if a.shape != r.shape:
            raise ValueError(f"{k}: shape {tuple(a.shape)} != reference {tuple(r.shape)}")
        d = float((a - r).abs().max()) if r.numel() else 0.0
        d = d if math.isfinite(d) else float("inf")
        scale = max(scale, float(r.abs().max()) if r.numel() else 0.0)
        each[k] = d
        if d > worst:
            worst, name = d, k
    return worst, scale, name, each


def section_parity(ctx: Context, rows: list) -> None:
    import torch

    from pwkit.model import runtime_options, spconv_available

    dev = str(ctx.device.type)
    combos = [(c, b, p) for c in PARITY_COMPONENTS for b in (("n/a",) if c == "dinov3" else ("torch", "spconv"))
              for p in ("fp32", "bf16")]
    if ctx.golden is None:
        why = f"skipped: golden not found (tried {', '.join(ctx.golden_tried)}; pass --golden PATH)"
        rows += [{"component": c, "backend": b, "precision": p, "device": dev, "status": why} for c, b, p in combos]
        raise _Skip(why.removeprefix("skipped: "))
    has_spconv = spconv_available()
    old_backend = runtime_options.conv_backend
    threads = torch.get_num_threads()
    try:
        for comp in PARITY_COMPONENTS:
            case = None
            for c, backend, precision in combos:
                if c != comp:
                    continue
                row = {"component": comp, "backend": backend, "precision": precision, "device": dev,
                       "tolerance": PARITY_TOL if precision == "fp32" else None}
                rows.append(row)
                if not (ctx.golden / GOLDEN_FILES[comp]).is_file():
                    row["status"] = f"skipped: golden file {GOLDEN_FILES[comp]} not found in {ctx.golden}"
                    continue
                if backend == "spconv" and not has_spconv:
                    row["status"] = "skipped: spconv not installed (CUDA: make setup-cuda)"
                    continue
                if ctx.left() < 5:
                    row["status"] = "skipped: section time budget used up"
                    continue
                try:
                    if case is None:
                        case = _parity_case(comp, ctx.golden, ctx.device)
                    model, run, ref = case
                    if backend != "n/a":
                        runtime_options.update(conv_backend=backend)
                    if backend == "spconv" and not ctx.cuda:
                        torch.set_num_threads(1)  # spconv's CPU build is racy with more threads
                    t0 = time.perf_counter()
                    with strict_fp32(), torch.inference_mode(), autocast(ctx.device, precision):
                        out = run(model)
                    sync(ctx.device)
                    worst, scale, name, each = _max_diff(out, ref)
                    row.update(max_abs_diff=worst, max_abs_ref=scale, worst_output=name,
                               per_output=each if len(each) > 1 else None,
                               seconds=round(time.perf_counter() - t0, 3),
                               passed=(worst <= PARITY_TOL) if precision == "fp32" else None,
                               status="ok" if precision != "fp32" or worst <= PARITY_TOL else "FAIL: above tolerance")
                except Exception as e:
                    row["status"] = f"error: {_err(e)}"
                finally:
                    torch.set_num_threads(threads)
                    runtime_options.update(conv_backend=old_backend)
                log(f"parity {comp:10s} {backend:6s} {precision}: {row.get('max_abs_diff', '-')} {row['status']}")
            del case
            free_memory(ctx.device)
    finally:
        runtime_options.update(conv_backend=old_backend)


# ---------------------------------------------------------------------- latency
def _domains_for(preset: str) -> list[str]:
    return ["droid", "behavior"] if preset == "large" else ["droid"]


def synthetic_batch(n_scene: int, n_robot: int, ds: int, fr: int, *, domain: str = "droid", seed: int = 0) -> dict:
    """A collated batch of one sample in the model's input layout: ``n_scene`` scene points in
    unique 1.5 cm voxels (a table plane with boxes on it), 11 x ``n_robot`` robot points (a gripper
    blob per step, in voxels of their own), two 320 x 180 RGB-D cameras, random features."""
    import numpy as np
    import torch

    rng = np.random.default_rng(seed)
    half = n_scene // 2
    side = max(80, math.ceil(math.sqrt(half * 1.1)))
    plane = rng.choice(side * side, size=half, replace=False)
    plane = np.stack([plane // side, plane % side, np.zeros_like(plane)], 1)
    nb = n_scene - half
    bs = max(20, math.ceil((nb * 1.1 / 30) ** 0.5))
    box = rng.choice(bs * bs * 30, size=nb, replace=False)
    box = np.stack([box // (30 * bs) + side // 4, (box // 30) % bs + side // 4, box % 30 + 1], 1)
    rob = []
    k = max(8, math.ceil(n_robot ** (1 / 3)))
    for t in range(11):
        r = rng.choice(k**3, size=n_robot, replace=False)
        rob.append(np.stack([r // (k * k) + 5 + (k + 1) * t, (r // k) % k + side // 3, r % k + 40], 1))
    scene = (np.concatenate([plane, box]) + 0.5) * 0.015
    robot = (np.stack(rob) + 0.5) * 0.015
    centre = np.concatenate([scene, robot[0]]).mean(0)
    scene, robot = scene - centre, robot - centre
    f32 = torch.float32
    s = torch.tensor(scene, dtype=f32)
    batch = {
        "scene_flows": s[None, None].expand(1, 11, n_scene, 3).contiguous(),
        "scene_features": torch.tensor(rng.standard_normal((1, 1, n_scene, ds)), dtype=f32),
        "scene_exists": torch.ones(1, 11, n_scene, dtype=torch.bool),
        "robot_flows": torch.tensor(robot, dtype=f32)[None],
        "robot_features": torch.tensor(rng.standard_normal((1, 11, n_robot, fr)), dtype=f32),
        "robot_exists": torch.ones(1, 11, n_robot, dtype=torch.bool),
        "__domain__": [domain],
    }
    K = torch.tensor([[260.0, 0, 159.5], [0, 260.0, 89.5], [0, 0, 1]])
    for i, ang in enumerate((-0.6, 0.6)):  # two cameras 1 m away, looking at the scene centre
        c, sn = math.cos(ang), math.sin(ang)
        R = torch.tensor([[c, sn, 0.0], [0.0, 0.0, -1.0], [-sn, c, 0.0]]) @ torch.tensor(
            [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        E = torch.eye(4)
        E[:3, :3] = R
        E[:3, 3] = torch.tensor([0.0, 0.0, 1.0])
        batch[f"cam{i}_initial_rgb"] = torch.tensor(rng.integers(0, 256, (1, 180, 320, 3)), dtype=torch.uint8)
        batch[f"cam{i}_initial_depth"] = torch.tensor(0.8 + 0.4 * rng.random((1, 180, 320)), dtype=f32)
        batch[f"cam{i}_intrinsic"] = K[None].clone()
        batch[f"cam{i}_extrinsic"] = E[None]
        batch[f"cam{i}_exists"] = torch.ones(1, dtype=torch.bool)
    return batch


def check_layout(model, manifest: dict) -> dict:
    """Whether the model's state dict has the manifest's keys, shapes and dtypes, in order."""
    mine = [[k, list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in model.state_dict().items()]
    ref = manifest["state_dict"]
    first = next((i for i, (a, b) in enumerate(zip(mine, ref, strict=False)) if a != b), None)
    ok = mine == ref
    return {"layout_matches_manifest": ok, "state_dict_tensors": len(mine),
            "manifest_tensors": len(ref), "first_mismatch": None if ok else (mine[first] if first is not None else "length")}


def _build(preset: str, device, **kw):
    import torch

    from pwkit.train import make_model

    torch.manual_seed(0)
    try:
        return make_model(preset, _domains_for(preset), shuffle_orders=False, device=str(device), **kw).eval()
    except Exception:
        if device.type == "cpu":
            raise
        model = make_model(preset, _domains_for(preset), shuffle_orders=False, **kw)  # build on CPU, then move
        return model.to(device).eval()


def latency_model(ctx: Context, preset: str, info: dict):
    """The preset's model on the device: random weights, or through a released-format file."""
    from pwkit.model import checkpoint

    if preset not in ctx.profile.file_presets or ctx.args.large_source == "random":
        info["source"] = "random weights"
        return _build(preset, ctx.device)
    man_path = ctx.golden / "manifests" / f"{LARGE_MANIFEST}.json" if ctx.golden else None
    model = _build(preset, ctx.device)
    if preset == "large":
        if man_path is None or not man_path.is_file():
            info["source"] = "random weights (manifest not found: layout unchecked)"
            return model
        info.update(check_layout(model, json.loads(man_path.read_text())), manifest=LARGE_MANIFEST)
    work = Path(tempfile.mkdtemp(prefix="pwkit-gpu-check-", dir=ctx.args.workdir))
    path = work / f"{preset}" / "model-best.pt"
    try:
        t0 = time.perf_counter()
        checkpoint.save(path, model, exp_name="gpu_check")
        info["file_write_s"] = round(time.perf_counter() - t0, 2)
        info["file_gib"] = round(path.stat().st_size / 2**30, 3)
        del model
        free_memory(ctx.device)
        t0 = time.perf_counter()
        model = checkpoint.load(path).build_model(device=ctx.device)
        sync(ctx.device)
        info["file_load_s"] = round(time.perf_counter() - t0, 2)
        info["source"] = "released-format file (random weights)"
    finally:
        path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            path.parent.rmdir()
            work.rmdir()
    return model.eval()


def section_latency(ctx: Context, rows: list) -> None:
    import torch

    p = ctx.profile
    dev = str(ctx.device.type)
    man_path = ctx.golden / "manifests" / f"{LARGE_MANIFEST}.json" if ctx.golden else None
    if ctx.profile.name == "cpu-smoke" and man_path is not None and man_path.is_file():
        # the large layout check of the GPU run, on the meta device (allocates nothing)
        from pwkit.model._pointworld import build_model

        man = json.loads(man_path.read_text())
        b = man["build"]
        m = build_model(b["ptv3_size"], b["predictor_dim"], ",".join(b["domains"]), device="meta")
        r = {"preset": "large", "what": "layout vs manifest (meta device)", "device": "meta", **check_layout(m, man)}
        r["status"] = "ok" if r["layout_matches_manifest"] else "FAIL: layout differs from the manifest"
        rows.append(r)
        del m
    for preset in p.latency_presets:
        base = {"preset": preset, "batch": 1, "scene_points": p.scene_points, "robot_points_per_step": p.robot_points,
                "device": dev, "timer": "cuda events" if ctx.cuda else "perf_counter",
                "memory": "torch.cuda.max_memory_allocated" if ctx.cuda else "process peak RSS"}
        need = 60 if preset in ("large",) and preset in p.file_presets else 15
        if ctx.left() < need:
            rows.append({**base, "status": f"skipped: section time budget used up (< {need} s left)"})
            continue
        info: dict = {}
        try:
            t0 = time.perf_counter()
            model = latency_model(ctx, preset, info)
            info["build_s"] = round(time.perf_counter() - t0, 2)
            info["parameters"] = sum(t.numel() for t in model.parameters())
            cfg = model.config
            batch = to_device(synthetic_batch(p.scene_points, p.robot_points, cfg["scene_features_dim"],
                                              cfg["robot_features_dim"], domain=model.domains[0]), ctx.device)
        except Exception as e:
            rows.append({**base, **info, "status": f"error: {_err(e)}"})
            log(f"latency {preset}: {rows[-1]['status']}")
            free_memory(ctx.device)
            continue
        for precision in ("fp32", "bf16"):
            row = {**base, **info, "precision": precision if precision == "fp32" else "bf16 autocast",
                   "tf32_matmul": bool(torch.backends.cuda.matmul.allow_tf32) if ctx.cuda else None,
                   "warmup": p.warmup, "repeats": p.repeats}
            rows.append(row)
            if ctx.left() < 5:
                row["status"] = "skipped: section time budget used up"
                continue
            try:
                with torch.inference_mode(), autocast(ctx.device, precision):
                    full = lambda m=model, b=batch: m(b)  # noqa: E731
                    full()  # first call (allocator, kernels) outside the timing
                    sync(ctx.device)
                    reset_peak(ctx.device)
                    ms = time_ms(full, ctx.device, warmup=p.warmup, repeats=p.repeats)
                    row["peak_mem_mib"] = round(peak_mib(ctx.device) or float("nan"), 1)
                    enc = model.encode_scene(batch)
                    dyn = lambda m=model, b=batch, e=enc: m(b, encoded_scene_feat0=e)  # noqa: E731
                    dms = time_ms(dyn, ctx.device, warmup=p.warmup, repeats=p.repeats)
                row.update(full_median_ms=round(_median(ms), 3), full_min_ms=round(min(ms), 3),
                           dynamics_median_ms=round(_median(dms), 3), dynamics_min_ms=round(min(dms), 3),
                           status="ok")
            except Exception as e:
                row["status"] = f"error: {_err(e)}"
            log(f"latency {preset} {precision}: full {row.get('full_median_ms', '-')} ms, dynamics "
                f"{row.get('dynamics_median_ms', '-')} ms, peak {row.get('peak_mem_mib', '-')} MiB {row['status']}")
        del model, batch
        free_memory(ctx.device)


def _median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


# ---------------------------------------------------------------------- plan
def section_plan(ctx: Context, rows: list) -> None:
    import dataclasses

    import numpy as np
    import torch

    from pwkit.data import PipelineConfig, iter_wds_samples, prepare_sample
    from pwkit.model import WorldModel
    from pwkit.plan import MPPIConfig, MPPIPlanner, PointGoal, WorldModelDynamics
    from pwkit.robot import PANDA_HOME, IKSolver
    from pwkit.train import get_preset, make_model

    p = ctx.profile
    preset = get_preset(p.plan_preset)
    torch.manual_seed(0)
    model = make_model(preset, ["droid"], shuffle_orders=False)
    wm = WorldModel(model, device=ctx.device, contract={"model_contract": {"max_scene_points": preset.max_scene_points}})
    raw = next(iter(iter_wds_samples(ctx.data, split="test")))
    sample = prepare_sample(raw, train=False, seed=42, domains=["droid"],
                            config=PipelineConfig(max_scene_points=preset.max_scene_points))
    dyn = WorldModelDynamics(wm, sample)
    pts = dyn.points.numpy()
    goal = PointGoal.translate(pts, np.argsort(pts[:, 2])[-64:], [0.1, 0.0, 0.0])  # the top-most points
    ik = IKSolver()
    q0 = np.array([*PANDA_HOME, 0.0])
    cfg = MPPIConfig(num_samples=p.plan_samples, num_iterations=p.plan_iterations)
    base = {"preset": preset.name, "device": str(ctx.device.type), "num_samples": cfg.num_samples,
            "num_iterations": cfg.num_iterations, "horizon": cfg.horizon, "chunks": cfg.horizon // dyn.chunk_steps,
            "scene_points": int(len(pts)), "robot_points_per_step": wm.num_robot_points,
            "scene": f"{raw.get('__key__', '?')} (sample shards, test split)", "timer": "perf_counter (synchronized)"}
    for precision in p.plan_precisions:
        row = {**base, "precision": precision if precision == "fp32" else "bf16 autocast"}
        rows.append(row)
        if ctx.left() < 5:
            row["status"] = "skipped: section time budget used up"
            continue
        try:
            wm.dtype = torch.bfloat16 if precision == "bf16" else None
            one = MPPIPlanner(dyn, dataclasses.replace(cfg, num_iterations=1), ik=ik)
            sync(ctx.device)
            t0 = time.perf_counter()
            r1 = one.plan(pts, q0, goal)  # warm-up and estimate: one iteration + the final rollout
            sync(ctx.device)
            t1 = time.perf_counter() - t0
            it1 = r1.history[0]["seconds"]
            projected = cfg.num_iterations * it1 + (t1 - it1)
            row.update(warmup_plan_1_iteration_s=round(t1, 3), projected_plan_s=round(projected, 3))
            if projected * 1.2 > ctx.left():
                row["status"] = (f"skipped: full plan projected {projected:.1f} s > {ctx.left():.0f} s left "
                                 "in the section budget (projected_plan_s is an estimate)")
                log(f"plan {precision}: {row['status']}")
                continue
            planner = MPPIPlanner(dyn, cfg, ik=ik)
            reset_peak(ctx.device)
            t0 = time.perf_counter()
            res = planner.plan(pts, q0, goal)
            sync(ctx.device)
            wall = time.perf_counter() - t0
            its = [h["seconds"] for h in res.history]
            row.update(plan_s=round(wall, 3), seconds_per_iteration_median=round(_median(its), 4),
                       final_rollout_s=round(wall - sum(its), 4), peak_mem_mib=round(peak_mib(ctx.device) or float("nan"), 1),
                       plan_cost=float(res.cost), status="ok")
        except Exception as e:
            row["status"] = f"error: {_err(e)}"
        log(f"plan {precision}: {row.get('plan_s', '-')} s per plan {row['status']}")
        free_memory(ctx.device)


# ---------------------------------------------------------------------- train
def section_train(ctx: Context, rows: list) -> None:
    import torch

    from pwkit.data import PipelineConfig, compute_norm_stats
    from pwkit.train import TrainConfig, Trainer, WdsBatches, get_preset, make_model

    p = ctx.profile
    preset = get_preset(p.train_preset)
    bs = p.train_batch or preset.batch_size
    row = {"preset": preset.name, "device": str(ctx.device.type), "batch_size": bs, "steps": p.train_steps,
           "warmup_steps": p.train_warmup, "data": str(ctx.data / "train"), "timer": "perf_counter (synchronized)"}
    rows.append(row)
    t0 = time.perf_counter()
    src = WdsBatches([ctx.data], "train", ["droid"], batch_size=bs, train=True, cache=True, drop_last=True,
                     max_samples=p.train_max_samples,
                     pipeline_config=PipelineConfig(max_scene_points=preset.max_scene_points))
    batches: list = []
    for epoch in range(4):  # up to 4 distinct batches; the timed steps cycle through them
        got = list(src(epoch))
        if not got:
            raise RuntimeError(f"no full batch of {bs} samples in {ctx.data}/train "
                               f"({len(src.samples(0))} samples prepared)")
        batches += got
        if len(batches) >= 4:
            break
    samples = list(src.samples(0))
    row["train_samples_prepared"] = len(samples)
    row["data_prep_s"] = round(time.perf_counter() - t0, 2)
    row["scene_points_mean"] = round(sum(int(b["scene_exists"][:, 0].sum()) for b in batches) / (len(batches) * bs), 1)
    stats = compute_norm_stats(samples).to_json()
    torch.manual_seed(0)
    model = make_model(preset, ["droid"], norm_stats=stats)
    tr = Trainer(model, TrainConfig(max_steps=10**9, progress=False, log_every=10**9), device=ctx.device)
    row["precision"] = "bf16 autocast" if tr.use_bf16 else "fp32"
    losses = []
    for i in range(p.train_warmup):
        losses.append(tr.train_step(batches[i % len(batches)])["loss"])
    sync(ctx.device)
    reset_peak(ctx.device)
    done, skipped = 0, 0
    t0 = time.perf_counter()
    for i in range(p.train_steps):
        if ctx.left() < 2:
            break
        out = tr.train_step(batches[(p.train_warmup + i) % len(batches)])
        losses.append(out["loss"])
        skipped += bool(out["skipped"])
        done += 1
    sync(ctx.device)
    dt = time.perf_counter() - t0
    row.update(steps_done=done, skipped_steps=skipped, seconds=round(dt, 3),
               samples_per_s=round(done * bs / dt, 3) if done else None,
               s_per_step=round(dt / done, 4) if done else None, loss_first=losses[0] if losses else None,
               loss_last=losses[-1] if losses else None, peak_mem_mib=round(peak_mib(ctx.device) or float("nan"), 1),
               status="ok" if done == p.train_steps else (f"ok: stopped by the time budget after {done} steps" if done
                                                          else "skipped: section time budget used up before the first step"))
    log(f"train {preset.name}: {row['samples_per_s']} samples/s {row['status']}")
    del tr, model, batches, samples
    free_memory(ctx.device)


# ---------------------------------------------------------------------- golden packs, merging
PACK_PARTS = ("ptv3", "dinov3", "pointworld", "manifest")


def pack_golden(src: Path, dst: Path, parts: list[str]) -> dict:
    """Write the fields of the golden fixtures that the parity check reads (same file names and
    keys, tensors unchanged) to ``dst``, for a machine that cannot take all of ``src`` along."""
    import torch

    dst.mkdir(parents=True, exist_ok=True)
    load = lambda name: torch.load(src / name, weights_only=True)  # noqa: E731
    sizes = {}
    for part in parts:
        if part == "manifest":
            name = f"manifests/{LARGE_MANIFEST}.json"
            (dst / "manifests").mkdir(exist_ok=True)
            (dst / name).write_bytes((src / name).read_bytes())
        else:
            name = GOLDEN_FILES[part]
            g = load(name)
            if part == "ptv3":
                v = g["variants"]["observability_init"]
                g = {"config": g["config"], "input": g["input"],
                     "variants": {"observability_init": {"state_dict": v["state_dict"], "output_feat": v["output_feat"]}}}
            elif part == "dinov3":
                g = {k: g[k] for k in ("config", "state_dict", "input", "get_intermediate_layers_kwargs",
                                       "concat_patch_tokens")}
            else:
                g = {**{k: g[k] for k in ("config", "norm_stats_json", "state_dict", "batch", "outputs")},
                     "dinov3_config": load("dinov3_tiny.pt")["config"]}
            torch.save(g, dst / name)
        sizes[name] = round((dst / name).stat().st_size / 2**20, 2)
    (dst / "README.txt").write_text(
        f"A subset of the golden fixtures of {src} (see its README.txt), written by benchmarks/gpu_check.py "
        f"--pack-golden: only the fields the GPU check's parity rows read, tensors unchanged.\nFiles (MiB): {sizes}\n")
    return sizes


def merge_reports(paths: list[str]) -> dict:
    """One report from the reports of several runs (e.g. one per --sections / --golden pack).

    Parity rows are merged by (component, backend, precision), a measured row replacing a
    skipped one; every other section is taken from the last run that did not skip it."""
    docs = [json.loads(Path(p).read_text()) for p in paths]
    out = {k: v for k, v in docs[0].items() if k != "sections"}
    out.update(merged_from=[str(p) for p in paths], sections={},
               runs=[{"file": str(p), "argv": d.get("argv"), "device_name": d.get("env", {}).get("device_name"),
                      "torch": d.get("env", {}).get("torch"), "total_s": d.get("total_s")} for p, d in zip(paths, docs, strict=True)],
               total_s=round(sum(d.get("total_s") or 0 for d in docs), 2))
    if len({r["device_name"] for r in out["runs"]}) > 1:
        out["warning"] = "the merged runs ran on different devices"
    for name in SECTIONS:
        cands = [d["sections"][name] for d in docs if name in d.get("sections", {})]
        if not cands:
            continue
        if name != "parity":
            ran = [c for c in cands if c.get("status") != "skipped"]
            out["sections"][name] = (ran or cands)[-1]
            continue
        def rank(r: dict) -> int:  # measured > skipped for another reason > skipped for a missing file
            st = str(r.get("status", ""))
            return 0 if not st.startswith("skipped") else (1 if "not found" not in st else 2)

        rows: dict = {}
        for c in cands:
            for r in c.get("rows", []):
                key = (r.get("component"), r.get("backend"), r.get("precision"))
                if key not in rows or rank(r) < rank(rows[key]):
                    rows[key] = r
        errors = [c["error"] for c in cands if c.get("error") and c.get("status") == "error"]
        out["sections"][name] = {
            "status": "error" if errors else ("ok" if any(c.get("status") == "ok" for c in cands) else cands[-1]["status"]),
            "error": "; ".join(errors) or None, "rows": list(rows.values()),
            "seconds": round(sum(c.get("seconds") or 0 for c in cands), 2)}
    return out


# ---------------------------------------------------------------------- driver
class _Skip(Exception):
    """A whole section skipped (its rows say why)."""


RUNNERS = {"parity": section_parity, "latency": section_latency, "plan": section_plan, "train": section_train}


def run_section(ctx: Context, name: str) -> None:
    budget = float(ctx.profile.budgets.get(name, 60))
    sec = {"status": "running", "budget_s": budget, "error": None, "rows": []}
    ctx.report.doc["sections"][name] = sec
    t0 = time.perf_counter()
    ctx.deadline = min(t0 + budget, ctx.hard_deadline)
    log(f"section {name} (budget {budget:.0f} s)")
    try:
        if ctx.hard_deadline - t0 < 5:
            raise _Skip(f"the whole-run time limit ({ctx.args.time_limit:.0f} s) is used up")
        RUNNERS[name](ctx, sec["rows"])
        sec["status"] = "ok"
    except _Skip as e:
        sec["status"], sec["error"] = "skipped", str(e)
    except BaseException as e:  # noqa: BLE001 - one failed section must still leave the report
        sec["status"], sec["error"] = "error", _err(e)
        sec["traceback"] = traceback.format_exc(limit=8)[-3000:]
        for r in sec["rows"]:
            r.setdefault("status", f"error: {sec['error']}")
        log(f"section {name} failed: {sec['error']}")
        if isinstance(e, KeyboardInterrupt):
            raise
    finally:
        sec["seconds"] = round(time.perf_counter() - t0, 2)
        with contextlib.suppress(Exception):
            free_memory(ctx.device)
        ctx.report.write()


def _fmt(v, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}{unit}"
    return f"{v}{unit}"


def table_rows(doc: dict) -> list[tuple[str, str, str, str]]:
    """(section, item, value, status) lines of the summary table (rows may be partial)."""
    out = []
    secs = doc.get("sections", {})
    g = lambda r, k: r.get(k, "?")  # noqa: E731
    for r in secs.get("parity", {}).get("rows", []):
        item = f"{g(r, 'component')} conv={g(r, 'backend')} {g(r, 'precision')} ({g(r, 'device')})"
        val = f"max abs diff {_fmt(r.get('max_abs_diff'))}" + (f" (tol {r['tolerance']:.0e})" if r.get("tolerance") else "")
        out.append(("parity", item, val if "max_abs_diff" in r else "-", r.get("status", "?")))
    for r in secs.get("latency", {}).get("rows", []):
        if "what" in r:
            out.append(("latency", f"{g(r, 'preset')} {r['what']}", f"{r.get('state_dict_tensors')} tensors",
                        r.get("status", "?")))
            continue
        item = (f"{g(r, 'preset')} {r.get('precision', '')} ({g(r, 'device')}) "
                f"{g(r, 'scene_points')}+11x{g(r, 'robot_points_per_step')} pts")
        val = (f"full {_fmt(r.get('full_median_ms'), ' ms')}, dynamics {_fmt(r.get('dynamics_median_ms'), ' ms')}, "
               f"peak {_fmt(r.get('peak_mem_mib'), ' MiB', 4)}")
        out.append(("latency", item, val, r.get("status", "?")))
    for r in secs.get("plan", {}).get("rows", []):
        item = (f"{g(r, 'preset')} {r.get('precision', '')} ({g(r, 'device')}) {g(r, 'num_samples')}x"
                f"{g(r, 'num_iterations')}x{g(r, 'chunks')} chunks, {g(r, 'scene_points')} pts")
        val = (f"{_fmt(r.get('plan_s'), ' s')}/plan ({_fmt(r.get('seconds_per_iteration_median'), ' s')}/it)"
               if "plan_s" in r else f"projected {_fmt(r.get('projected_plan_s'), ' s')}/plan")
        out.append(("plan", item, val, r.get("status", "?")))
    for r in secs.get("train", {}).get("rows", []):
        item = (f"{g(r, 'preset')} {r.get('precision', '')} ({g(r, 'device')}) batch {g(r, 'batch_size')}, "
                f"{r.get('steps_done', 0)} steps")
        out.append(("train", item, f"{_fmt(r.get('samples_per_s'))} samples/s", r.get("status", "?")))
    for name, sec in secs.items():
        if sec.get("status") in ("error", "skipped") and sec.get("error"):
            out.append((name, "section", "-", f"{sec['status']}: {sec['error']}"))
    return out


def print_table(doc: dict) -> str:
    lines = table_rows(doc)
    w = [max([len(x[i]) for x in lines] + [len(h)]) for i, h in enumerate(("section", "item", "value"))]
    head = f"{'section':{w[0]}}  {'item':{w[1]}}  {'value':{w[2]}}  status"
    text = "\n".join([head, "-" * len(head)] + [f"{a:{w[0]}}  {b:{w[1]}}  {c:{w[2]}}  {d}" for a, b, c, d in lines])
    env = doc.get("env", {})
    text = (f"pwkit gpu_check ({doc['mode']}): {env.get('device_name', '?')}, torch {env.get('torch', '?')} "
            f"(CUDA {env.get('torch_cuda')}), {doc.get('total_s', 0):.1f} s\n") + text
    print(text, flush=True)
    return text


def markdown(doc: dict) -> str:
    env = doc.get("env", {})
    head = (f"GPU check ({doc['mode']}) on {env.get('device_name', '?')}, torch {env.get('torch', '?')}, "
            f"CUDA {env.get('torch_cuda')}, pwkit {env.get('pwkit')} @ {env.get('git_commit')}, "
            f"{doc.get('total_s', 0):.0f} s in all.\n\n| section | item | value | status |\n| --- | --- | --- | --- |\n")
    return head + "".join(f"| {a} | {b} | {c} | {d} |\n" for a, b, c, d in table_rows(doc))


def _watchdog(ctx: Context, limit: float) -> threading.Timer:
    def fire():
        doc = ctx.report.doc
        doc["aborted"] = f"time limit of {limit:.0f} s reached"
        for s in doc["sections"].values():
            if s.get("status") == "running":
                s["status"], s["error"] = "error", f"aborted: whole-run time limit of {limit:.0f} s reached"
        for name in getattr(ctx, "sections", []):
            doc["sections"].setdefault(name, {"status": "skipped", "error": "not reached before the time limit",
                                              "rows": [], "seconds": 0.0})
        doc["total_s"] = round(time.perf_counter() - ctx.t_start, 2)
        with contextlib.suppress(Exception):
            ctx.report.write()
            print_table(doc)
        os._exit(3)

    t = threading.Timer(limit, fire)
    t.daemon = True
    t.start()
    return t


def main(argv: list[str] | None = None, *, watchdog: bool = True) -> int:
    """Run the check; returns 0 when every section ran and no fp32 parity row or layout check
    failed, 1 otherwise, 2 when CUDA is missing outside ``--cpu-smoke``. ``watchdog=False``
    (in-process callers) drops the thread that ends the process at ``--time-limit``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:8]))
    ap.add_argument("--out", required=True, help="folder for gpu_check.json and gpu_check.md")
    ap.add_argument("--cpu-smoke", action="store_true", help="tiny sizes on the CPU (the CI test of this script)")
    ap.add_argument("--golden", default=None,
                    help="golden fixtures folder (default: $PWKIT_GOLDEN, ../shared/golden, ./shared/golden)")
    ap.add_argument("--data", default=str(REPO / "data" / "samples" / "wds"), help="WDS root of the sample shards")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma list of {list(SECTIONS)}")
    ap.add_argument("--large-source", choices=("file", "random"), default="file",
                    help="large preset weights: through a released-format file (default) or random in memory")
    ap.add_argument("--workdir", default=None, help="where the temporary large checkpoint is written (default: $TMPDIR)")
    ap.add_argument("--time-limit", type=float, default=None,
                    help="hard limit of the whole run in seconds (default 470; 170 with --cpu-smoke)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's; 1 with --cpu-smoke)")
    ap.add_argument("--pack-golden", metavar="DIR", default=None,
                    help="measure nothing: write the golden fields the parity check reads to DIR (see --pack-parts)")
    ap.add_argument("--pack-parts", default=",".join(PACK_PARTS), help=f"parts for --pack-golden, of {list(PACK_PARTS)}")
    ap.add_argument("--merge", nargs="+", metavar="JSON", default=None,
                    help="measure nothing: merge the gpu_check.json files of several runs into OUT")
    args = ap.parse_args(argv)
    if args.pack_golden:
        src, _ = find_golden(args.golden)
        if src is None:
            ap.error("--pack-golden: golden fixtures not found (pass --golden PATH)")
        parts = [s.strip() for s in args.pack_parts.split(",") if s.strip()]
        if any(x not in PACK_PARTS for x in parts):
            ap.error(f"--pack-parts: choose from {list(PACK_PARTS)}, got {parts}")
        print(json.dumps({"pack_golden": args.pack_golden, "from": str(src), "mib": pack_golden(src, Path(args.pack_golden), parts)}))
        return 0
    if args.merge:
        doc = merge_reports(args.merge)
        Report(Path(args.out), doc).write()
        print_table(doc)
        atomic_write_text(Path(args.out) / "gpu_check.md", markdown(doc))
        return 0
    t_start = time.perf_counter()
    profile = CPU_SMOKE if args.cpu_smoke else GPU
    args.time_limit = float(args.time_limit or profile.time_limit_s)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        ap.error(f"--sections: unknown {unknown}; choose from {list(SECTIONS)}")

    import torch

    threads = args.threads or (1 if args.cpu_smoke else None)
    if threads:
        torch.set_num_threads(threads)
    device = torch.device("cpu" if args.cpu_smoke else "cuda")
    doc = {"schema": SCHEMA, "mode": profile.name, "device": device.type,
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": list(argv if argv is not None else sys.argv[1:]),
           "profile": asdict(profile), "env": {}, "sections": {}}
    report = Report(Path(args.out), doc)
    ctx = Context(args, profile, device, report, t_start)
    ctx.sections = sections
    timer = _watchdog(ctx, args.time_limit) if watchdog else None
    try:
        try:
            doc["env"] = section_env(ctx)
        except Exception as e:
            doc["env"] = {"error": _err(e)}
        if not args.cpu_smoke and not torch.cuda.is_available():
            doc["error"] = "CUDA is not available to torch (install a CUDA build: make setup-cuda); use --cpu-smoke on a CPU"
            for s in sections:
                doc["sections"][s] = {"status": "skipped", "error": "no CUDA device", "rows": [], "seconds": 0.0}
            log(doc["error"])
        else:
            log(f"{profile.name} on {doc['env'].get('device_name', device)}: sections {sections}, "
                f"golden {ctx.golden or 'not found'}")
            report.write()
            for name in sections:
                run_section(ctx, name)
        doc["total_s"] = round(time.perf_counter() - t_start, 2)
        report.write()
        text = print_table(doc)
        atomic_write_text(Path(args.out) / "gpu_check.md", markdown(doc))
        del text
    finally:
        if timer is not None:
            timer.cancel()
    if doc.get("error"):
        return 2
    failed = [n for n, s in doc["sections"].items() if s["status"] == "error"]
    bad_parity = [r for r in doc["sections"].get("parity", {}).get("rows", []) if r.get("passed") is False]
    bad_layout = [r for r in doc["sections"].get("latency", {}).get("rows", []) if r.get("layout_matches_manifest") is False]
    return 1 if failed or bad_parity or bad_layout else 0


if __name__ == "__main__":
    raise SystemExit(main())
