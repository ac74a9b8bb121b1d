"""Batched forward kinematics over a URDF's kinematic tree, in plain torch.

pytorch-kinematics walks every frame of the tree one transform at a time with generic 4x4
products; for the flat batches PointWorld needs (B x T configurations, thousands at a time) a
tree of rotation/translation pairs is several times faster and computes only the ancestors of
the links that were asked for. ``tests/robot`` checks it against yourdfpy and pytorch-kinematics.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pwkit.errors import AssetError


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str  # revolute | continuous | prismatic | fixed
    parent: str
    child: str
    R0: np.ndarray  # (3, 3) origin rotation
    t0: np.ndarray  # (3,) origin translation
    axis: np.ndarray  # (3,) unit axis in the child frame


def _rpy_to_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def parse_joints(root: ET.Element, source: str) -> dict[str, _Joint]:
    """Joints of a URDF keyed by *child* link."""
    by_child = {}
    for j in root.iter("joint"):
        try:
            origin = j.find("origin")
            xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            axis_el = j.find("axis")
            axis = np.array([float(v) for v in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()])
            jt = j.get("type")
            if jt == "floating" or jt == "planar":
                raise AssetError(f"{source}: joint {j.get('name')!r} has unsupported type {jt!r}")
            by_child[j.find("child").get("link")] = _Joint(
                name=j.get("name"), type=jt, parent=j.find("parent").get("link"),
                child=j.find("child").get("link"), R0=_rpy_to_matrix(*rpy), t0=np.array(xyz),
                axis=axis / max(np.linalg.norm(axis), 1e-12),
            )  # fmt: skip
        except (AttributeError, ValueError) as e:
            raise AssetError(f"{source}: malformed joint {j.get('name')!r} ({e})") from e
    return by_child


class TreeFK:
    """Forward kinematics of a URDF tree for flat batches of full joint vectors."""

    def __init__(self, root: ET.Element, joint_order: tuple[str, ...], source: str = "URDF"):
        self._by_child = parse_joints(root, source)
        self._col = {n: i for i, n in enumerate(joint_order)}
        self._consts: dict[tuple, dict[str, tuple]] = {}

    def _const(self, dtype, device):
        """Per joint: C = [R0 | R0 K | R0 K^2] (3, 9) and t0, with K the axis' cross matrix.

        A revolute joint then turns a parent rotation Rp into
        ``Rp R0 (I + sin(q) K + (1 - cos(q)) K^2) = Rp C[:, :3] + sin(q) Rp C[:, 3:6] +
        (1 - cos(q)) Rp C[:, 6:]``: one (3M, 3) x (3, 9) GEMM and a few elementwise ops, far
        cheaper than batched 3x3 matrix products.
        """
        import torch

        key = (dtype, str(device))
        if key not in self._consts:
            consts = {}
            for c, j in self._by_child.items():
                x, y, z = j.axis
                K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
                C = np.concatenate([j.R0, j.R0 @ K, j.R0 @ K @ K], axis=1)
                consts[c] = (torch.as_tensor(C, dtype=dtype, device=device),
                             torch.as_tensor(j.t0, dtype=dtype, device=device),
                             torch.as_tensor(j.R0 @ j.axis, dtype=dtype, device=device))  # fmt: skip
            self._consts[key] = consts
        return self._consts[key]

    def __call__(self, q_all, links):
        """q_all: (M, J_all) torch; returns {link: (R (M, 3, 3), t (M, 3))} in the root frame."""
        import torch

        consts = self._const(q_all.dtype, q_all.device)
        M = q_all.shape[0]
        cache: dict[str, tuple] = {}

        def pose(link: str):
            if link in cache:
                return cache[link]
            j = self._by_child.get(link)
            if j is None:  # the root: identity, kept implicit
                out = (None, None)
            else:
                C, t0, axis_parent = consts[link]
                Rp, tp = pose(j.parent)
                revolute = j.type in ("revolute", "continuous")
                if Rp is None:
                    RC = C.expand(M, 3, 9)
                    t = t0.expand(M, 3)
                else:
                    RC = (Rp.reshape(M * 3, 3) @ (C if revolute else C[:, :3])).reshape(M, 3, -1)
                    t = (Rp.reshape(M * 3, 3) @ t0).reshape(M, 3) + tp
                if revolute:
                    theta = q_all[:, self._col[j.name], None, None]
                    R = RC[..., :3] + theta.sin() * RC[..., 3:6] + (1 - theta.cos()) * RC[..., 6:]
                else:
                    R = RC[..., :3]
                    if j.type == "prismatic":
                        d = q_all[:, self._col[j.name], None]
                        a = axis_parent if Rp is None else (Rp @ axis_parent)
                        t = t + a * d
                out = (R.contiguous(), t)
            cache[link] = out
            return out

        result = {}
        eye = torch.eye(3, dtype=q_all.dtype, device=q_all.device)
        for link in links:
            R, t = pose(link)
            if R is None:
                R, t = eye.expand(M, 3, 3), q_all.new_zeros(M, 3)
            result[link] = (R, t)
        return result
