"""Normalisation statistics in the official ``norm_stats.json`` layout: compute, read, write.

Layout::

    {"statistics": {domain: {"robot_features": {"mean": [Fr], "variance": [Fr]},
                             "scene_features": {"mean": [Ds], "variance": [Ds]}}},
     "per_timestep_statistics": {domain: {"gt_scene_flows_relative":
                             {"timestep_0": {"mean": [3], "variance": [3]}, ...}}}}

The official file is read from a folder holding exactly one ``norm_stats.json``. Statistics are
population mean / variance over real (``exists``) points: every robot point of every step, every
scene point (t = 0 features), and per step the GT displacement from t = 0 of supervised points.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pwkit._io import atomic_write_json
from pwkit.errors import ConfigError, FormatError

from . import _keys as K

FILENAME = "norm_stats.json"
OUTPUT_KEY = K.GT_SCENE_FLOWS_RELATIVE


@dataclass
class NormStats:
    """Per-domain statistics (float64 numpy arrays)."""

    robot_mean: dict[str, np.ndarray] = field(default_factory=dict)
    robot_var: dict[str, np.ndarray] = field(default_factory=dict)
    scene_mean: dict[str, np.ndarray] = field(default_factory=dict)
    scene_var: dict[str, np.ndarray] = field(default_factory=dict)
    step_mean: dict[str, np.ndarray] = field(default_factory=dict)
    """domain -> (T, 3) mean of ``gt_scene_flows_relative`` per step."""
    step_var: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def domains(self) -> list[str]:
        return list(self.robot_mean)

    def to_json(self) -> dict:
        """The official JSON object."""
        stats, per = {}, {}
        for d in self.domains:
            stats[d] = {
                K.ROBOT_FEATURES: {"mean": self.robot_mean[d].tolist(), "variance": self.robot_var[d].tolist()},
                K.SCENE_FEATURES: {"mean": self.scene_mean[d].tolist(), "variance": self.scene_var[d].tolist()},
            }
            per[d] = {
                OUTPUT_KEY: {
                    f"timestep_{t}": {"mean": self.step_mean[d][t].tolist(), "variance": self.step_var[d][t].tolist()}
                    for t in range(self.step_mean[d].shape[0])
                }
            }
        return {"statistics": stats, "per_timestep_statistics": per}

    @classmethod
    def from_json(cls, data: dict, *, where: str = "norm_stats") -> NormStats:
        """Parse the official JSON object (validating its layout)."""
        for k in ("statistics", "per_timestep_statistics"):
            if not isinstance(data.get(k), dict):
                raise FormatError(f"{where}: missing top-level object {k!r}")
        ns = cls()
        for d, entry in data["statistics"].items():
            try:
                ns.robot_mean[d] = np.asarray(entry[K.ROBOT_FEATURES]["mean"], np.float64)
                ns.robot_var[d] = np.asarray(entry[K.ROBOT_FEATURES]["variance"], np.float64)
                ns.scene_mean[d] = np.asarray(entry[K.SCENE_FEATURES]["mean"], np.float64)
                ns.scene_var[d] = np.asarray(entry[K.SCENE_FEATURES]["variance"], np.float64)
                steps = data["per_timestep_statistics"][d][OUTPUT_KEY]
            except (KeyError, TypeError) as exc:
                raise FormatError(f"{where}: domain {d!r} lacks {exc} (expected the official layout)") from exc
            T = len(steps)
            try:
                ns.step_mean[d] = np.stack([np.asarray(steps[f"timestep_{t}"]["mean"], np.float64) for t in range(T)])
                ns.step_var[d] = np.stack([np.asarray(steps[f"timestep_{t}"]["variance"], np.float64) for t in range(T)])
            except KeyError as exc:
                raise FormatError(f"{where}: domain {d!r}: {OUTPUT_KEY} lacks {exc}") from exc
        return ns

    def buffers(self, domains: Sequence[str], *, var_floor: float = 1e-6):
        """Model buffers as the official loader builds them: (per_step_mean (D, T, 3),
        per_step_var, robot_mean (D, Fr), robot_var, scene_mean (D, Ds), scene_var), float32
        torch tensors, variances clamped to at least ``var_floor``."""
        import torch

        missing = [d for d in domains if d not in self.robot_mean]
        if missing:
            raise ConfigError(f"norm stats have no domain(s) {missing}; they hold {self.domains}")

        def st(src):
            return torch.stack([torch.tensor(src[d], dtype=torch.float32) for d in domains])

        return (
            st(self.step_mean), st(self.step_var).clamp(min=var_floor),
            st(self.robot_mean), st(self.robot_var).clamp(min=var_floor),
            st(self.scene_mean), st(self.scene_var).clamp(min=var_floor),
        )  # fmt: skip


def load_norm_stats(path: str | os.PathLike) -> NormStats:
    """Read ``norm_stats.json`` (a file, or a folder holding it as the official loader expects)."""
    p = Path(path)
    if p.is_dir():
        jsons = sorted(q.name for q in p.glob("*.json"))
        if FILENAME not in jsons:
            raise FormatError(f"{p}: no {FILENAME} (found {jsons})")
        if len(jsons) > 1:
            raise FormatError(f"{p}: the official loader expects only {FILENAME}, found {jsons}")
        p = p / FILENAME
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FormatError(f"{p}: unreadable JSON ({exc})") from exc
    return NormStats.from_json(data, where=str(p))


def save_norm_stats(stats: NormStats, path: str | os.PathLike) -> Path:
    """Write the official layout to ``path`` (a ``.json`` file, or a folder to hold
    ``norm_stats.json``); temp file then rename."""
    p = Path(path)
    if p.suffix != ".json":
        p = p / FILENAME
    return atomic_write_json(p, stats.to_json(), indent=2, newline=False)


class _Acc:
    def __init__(self):
        self.n = 0
        self.s = None
        self.ss = None

    def add(self, x: np.ndarray) -> None:  # x (M, F)
        x = np.asarray(x, np.float64)
        if x.shape[0] == 0:
            return
        if self.s is None:
            self.s = np.zeros(x.shape[1])
            self.ss = np.zeros(x.shape[1])
        self.n += x.shape[0]
        self.s += x.sum(0)
        self.ss += (x * x).sum(0)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        if self.n == 0:
            raise ConfigError("compute_norm_stats: no points seen")
        m = self.s / self.n
        return m, np.maximum(self.ss / self.n - m * m, 0.0)


def compute_norm_stats(samples: Iterable[dict]) -> NormStats:
    """Statistics from prepared samples (`prepare_sample` outputs) or collated batches.

    Args:
        samples: dicts with ``robot_features``, ``scene_features``, ``gt_scene_flows_relative``
            and ``__domain__`` (batched ones also with ``scene_exists`` / ``robot_exists``).

    Returns:
        `NormStats` per domain found.
    """
    accs: dict[str, dict] = {}
    for s in samples:
        rf = np.asarray(s[K.ROBOT_FEATURES])
        batched = rf.ndim == 4
        doms = s[K.DOMAIN] if batched else [s[K.DOMAIN]]
        B = rf.shape[0] if batched else 1
        for b in range(B):
            d = doms[b]
            a = accs.setdefault(d, {"r": _Acc(), "s": _Acc(), "t": None})
            r = rf[b] if batched else rf
            sf = np.asarray(s[K.SCENE_FEATURES])[b] if batched else np.asarray(s[K.SCENE_FEATURES])
            rel = np.asarray(s[K.GT_SCENE_FLOWS_RELATIVE])[b] if batched else np.asarray(s[K.GT_SCENE_FLOWS_RELATIVE])
            rex = np.asarray(s[K.ROBOT_EXISTS])[b] if batched else np.ones(r.shape[:2], bool)
            sex = np.asarray(s[K.SCENE_EXISTS])[b] if batched else np.ones(rel.shape[:2], bool)
            sup = np.asarray(s[K.SCENE_SUPERVISED_MASK])[b] if batched else np.asarray(s.get(K.SCENE_SUPERVISED_MASK, sex))
            a["r"].add(r[rex])
            a["s"].add(sf[0][sex[0]])
            if a["t"] is None:
                a["t"] = [_Acc() for _ in range(rel.shape[0])]
            for t in range(rel.shape[0]):
                m = sex[t] & (sup[t] if t > 0 else np.ones_like(sup[t]))
                a["t"][t].add(rel[t][m])
    ns = NormStats()
    for d, a in accs.items():
        ns.robot_mean[d], ns.robot_var[d] = a["r"].result()
        ns.scene_mean[d], ns.scene_var[d] = a["s"].result()
        ms, vs = zip(*(acc.result() for acc in a["t"]), strict=True)
        ns.step_mean[d], ns.step_var[d] = np.stack(ms), np.stack(vs)
    return ns
