"""pwkit's one inverse kinematics: batched damped least squares for a tool frame of an embodiment.

Conventions: joints in rad, poses ``T_base_ee`` as (..., 4, 4) in the robot base frame (pwkit's
world), metres. The end effector is a link of the embodiment's URDF plus a fixed offset
``T_link_ee``; the default for the DROID setup is pwkit's one tool frame,
:data:`pwkit.robot.DROID_T_LINK8_TCP` (0.15 m along ``panda_link8``'s z axis). The arm chain is
read from the embodiment's URDF (origins, axes, limits), so forward kinematics and the geometric
Jacobian cost a handful of batched 4x4 products; :meth:`IKSolver.fk` agrees with
:meth:`pwkit.robot.Embodiment.fk`. Planning (torch, thousands of targets) and execution (numpy,
one pose after another: :meth:`IKSolver.solve_numpy`) both use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from pwkit.errors import ConfigError, ShapeError, UnknownNameError
from pwkit.geometry import so3_exp, so3_log
from pwkit.robot._droid import DROID_T_LINK8_TCP, PLAN_LIMIT_MARGIN


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])  # fmt: skip


@dataclass
class IKResult:
    """What :meth:`IKSolver.solve` returns (torch tensors, leading dims of the targets).

    Attributes:
        q: (..., J) the embodiment's full joint vector (arm joints solved, others from ``q_init``).
        pos_err: (...,) position error, m. rot_err: (...,) rotation error, rad.
        reachable: (...,) bool, ``pos_err <= pos_tol`` and ``rot_err <= rot_tol``.
        iterations: number of iterations run.
    """

    q: torch.Tensor
    pos_err: torch.Tensor
    rot_err: torch.Tensor
    reachable: torch.Tensor
    iterations: int


class IKSolver:
    """Damped least squares on the serial chain from the base link to ``ee_link``.

    Args:
        embodiment: a :class:`pwkit.robot.Embodiment` (default: the DROID Franka + Robotiq).
        ee_link: link carrying the end effector.
        T_link_ee: (4, 4) fixed offset of the end effector in ``ee_link`` (default: the DROID
            tool frame when ``ee_link`` is ``panda_link8``, identity otherwise).
        damping: lambda of ``dq = J^T (J J^T + lambda^2 I)^-1 e``.
        rot_weight: metres per radian when mixing rotation and position errors.
        max_step: largest joint step per iteration (rad, norm over the chain).
        limit_margin: solutions stay this far inside the joint limits, rad (default
            :data:`PLAN_LIMIT_MARGIN`, inside the margin pwkit.control keeps at execution).
    """

    def __init__(self, embodiment=None, *, ee_link: str = "panda_link8", T_link_ee=None,
                 damping: float = 0.02, rot_weight: float = 0.2, max_step: float = 0.5,
                 limit_margin: float = PLAN_LIMIT_MARGIN) -> None:  # fmt: skip
        if embodiment is None:
            from pwkit.robot import franka_robotiq_2f85

            embodiment = franka_robotiq_2f85()
        self.embodiment = embodiment
        self.ee_link = ee_link
        if T_link_ee is None:
            T_link_ee = DROID_T_LINK8_TCP if ee_link == "panda_link8" else np.eye(4)
        T_link_ee = np.asarray(T_link_ee, dtype=np.float64)
        if T_link_ee.shape != (4, 4):
            raise ShapeError(f"T_link_ee: expected shape (4, 4), got {T_link_ee.shape}")
        self.T_link_ee = T_link_ee
        for name, v in (("damping", damping), ("max_step", max_step)):
            if not v > 0:
                raise ConfigError(f"{name}: expected > 0, got {v!r}")
        self.damping, self.rot_weight, self.max_step = float(damping), float(rot_weight), float(max_step)
        self._parse_chain(ee_link)
        lo, hi = embodiment.joint_limits
        self.lower = torch.as_tensor(lo[self.chain_index] + limit_margin)
        self.upper = torch.as_tensor(hi[self.chain_index] - limit_margin)

    # ---------------------------------------------------------------------------------- chain
    def _parse_chain(self, ee_link: str) -> None:
        root = self.embodiment._xml
        by_child = {j.find("child").get("link"): j for j in root.iter("joint")}
        if ee_link not in {link.get("name") for link in root.iter("link")}:
            raise UnknownNameError(f"ee_link: unknown link {ee_link!r}; links: {list(self.embodiment.link_names)}")
        joints = []
        link = ee_link
        while link in by_child:
            joints.append(by_child[link])
            link = by_child[link].find("parent").get("link")
        joints.reverse()
        consts, axes, index = [], [], []
        pending = np.eye(4)
        names = list(self.embodiment.joint_names)
        for j in joints:
            o = j.find("origin")
            xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
            rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = _rpy(*rpy), xyz
            pending = pending @ T
            jtype = j.get("type")
            if jtype == "fixed":
                continue
            if jtype not in ("revolute", "continuous"):
                raise ConfigError(f"IKSolver: joint {j.get('name')!r} of type {jtype!r} is not supported "
                                  "(revolute or continuous only)")  # fmt: skip
            if j.get("name") not in names:
                raise ConfigError(f"IKSolver: chain joint {j.get('name')!r} is a mimic joint; not supported")
            ax = j.find("axis")
            a = np.array([float(v) for v in (ax.get("xyz") if ax is not None else "1 0 0").split()])
            consts.append(pending)
            axes.append(a / np.linalg.norm(a))
            index.append(names.index(j.get("name")))
            pending = np.eye(4)
        if not index:
            raise ConfigError(f"ee_link: no movable joint between the base and {ee_link!r}")
        self._consts = torch.as_tensor(np.stack(consts))  # (n, 4, 4) parent -> joint frame
        self._axes = torch.as_tensor(np.stack(axes))  # (n, 3) in joint frame
        self._tail = torch.as_tensor(pending @ self.T_link_ee)  # last joint frame -> ee
        self.chain_index = np.asarray(index)
        self.chain_joints = tuple(names[i] for i in index)

    @property
    def num_chain_joints(self) -> int:
        return len(self.chain_index)

    def _fk_chain(self, qc: torch.Tensor, *, jacobian: bool):
        """qc (M, n) -> T_base_ee (M, 4, 4) and optionally J (M, 6, n) [linear; angular]."""
        dt = qc.dtype
        M, n = qc.shape
        consts, axes = self._consts.to(dt), self._axes.to(dt)
        T = torch.eye(4, dtype=dt).expand(M, 4, 4)
        origins, zs = [], []
        for i in range(n):
            T = T @ consts[i]
            R = so3_exp(axes[i] * qc[:, i : i + 1])
            Tj = torch.zeros(M, 4, 4, dtype=dt)
            Tj[:, :3, :3] = R
            Tj[:, 3, 3] = 1
            if jacobian:
                origins.append(T[:, :3, 3])
                zs.append(T[:, :3, :3] @ axes[i])
            T = T @ Tj
        T = T @ self._tail.to(dt)
        if not jacobian:
            return T, None
        z = torch.stack(zs, -1)  # (M, 3, n)
        o = torch.stack(origins, -1)
        p = T[:, :3, 3:4]
        Jv = torch.linalg.cross(z, p - o, dim=1)
        return T, torch.cat([Jv, z], 1)

    def fk(self, q) -> torch.Tensor:
        """End-effector poses ``T_base_ee`` (..., 4, 4) for full joint vectors q (..., J)."""
        q = torch.as_tensor(np.asarray(q) if not isinstance(q, torch.Tensor) else q)
        if q.ndim == 0 or q.shape[-1] != self.embodiment.num_joints:
            raise ShapeError(f"q: expected shape (..., {self.embodiment.num_joints}), got {tuple(q.shape)}")
        if not q.is_floating_point():
            q = q.double()
        lead = q.shape[:-1]
        T, _ = self._fk_chain(q.reshape(-1, q.shape[-1])[:, self.chain_index], jacobian=False)
        return T.reshape(*lead, 4, 4)

    # ---------------------------------------------------------------------------------- solve
    def solve(self, T_target, q_init, *, iters: int = 50, pos_tol: float = 5e-4, rot_tol: float = 5e-3,
              restarts: int = 0, rng: np.random.Generator | int | None = 0,
              lower=None, upper=None) -> IKResult:  # fmt: skip
        """Solve for arm joints placing the end effector at ``T_target``.

        Args:
            T_target: (..., 4, 4) target poses, base frame.
            q_init: (J,) or (..., J) initial full joint vectors (broadcast to the targets); joints
                outside the chain (the gripper) are passed through.
            iters: DLS iterations (stops early once every target is within tolerance).
            pos_tol, rot_tol: reachability tolerances, m and rad.
            restarts: extra attempts from random configurations (drawn from ``rng``) for
                targets still out of tolerance.
            rng: seed or generator for the restarts.
            lower, upper: (n,) limits of the chain joints to keep to instead of the embodiment's
                (less the solver's margin), e.g. the joint limits of a particular Franka model.

        Returns:
            :class:`IKResult`; unreachable targets keep the closest solution found.
        """
        Tt = torch.as_tensor(np.asarray(T_target) if not isinstance(T_target, torch.Tensor) else T_target)
        if Tt.ndim < 2 or tuple(Tt.shape[-2:]) != (4, 4):
            raise ShapeError(f"T_target: expected shape (..., 4, 4), got {tuple(Tt.shape)}")
        J = self.embodiment.num_joints
        q0 = torch.as_tensor(np.asarray(q_init) if not isinstance(q_init, torch.Tensor) else q_init)
        if q0.ndim == 0 or q0.shape[-1] != J:
            raise ShapeError(f"q_init: expected shape (..., {J}), got {tuple(q0.shape)}")
        dt = torch.float64 if torch.float64 in (Tt.dtype, q0.dtype) else torch.float32
        lead = Tt.shape[:-2]
        try:
            q0 = torch.broadcast_to(q0.to(dt), (*lead, J))
        except RuntimeError as e:
            raise ShapeError(f"q_init: shape {tuple(q0.shape)} does not broadcast to targets {tuple(lead)}") from e
        Tf = Tt.to(dt).reshape(-1, 4, 4)
        qf = q0.reshape(-1, J).clone()
        lo = self.lower if lower is None else torch.as_tensor(np.asarray(lower, dtype=np.float64))
        hi = self.upper if upper is None else torch.as_tensor(np.asarray(upper, dtype=np.float64))
        if lo.shape != (self.num_chain_joints,) or hi.shape != (self.num_chain_joints,):
            raise ShapeError(f"lower/upper: expected shape ({self.num_chain_joints},), got "
                             f"{tuple(lo.shape)} and {tuple(hi.shape)}")  # fmt: skip
        qc, pe, re, it = self._dls(Tf, qf[:, self.chain_index], iters, pos_tol, rot_tol, lo, hi)
        if restarts > 0:
            gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            lo_np, hi_np = lo.numpy(), hi.numpy()
            for _ in range(restarts):
                bad = (pe > pos_tol) | (re > rot_tol)
                if not bool(bad.any()):
                    break
                idx = bad.nonzero().squeeze(-1)
                qr = torch.as_tensor(gen.uniform(lo_np, hi_np, (len(idx), len(lo_np))), dtype=dt)
                qc2, pe2, re2, it2 = self._dls(Tf[idx], qr, iters, pos_tol, rot_tol, lo, hi)
                better = (pe2 + self.rot_weight * re2) < (pe[idx] + self.rot_weight * re[idx])
                sel = idx[better]
                qc[sel], pe[sel], re[sel] = qc2[better], pe2[better], re2[better]
                it += it2
        qf[:, self.chain_index] = qc
        return IKResult(qf.reshape(*lead, J), pe.reshape(lead), re.reshape(lead),
                        ((pe <= pos_tol) & (re <= rot_tol)).reshape(lead), it)  # fmt: skip

    def _dls(self, Tt, qc, iters, pos_tol, rot_tol, lo, hi):
        lo, hi = lo.to(qc.dtype), hi.to(qc.dtype)
        qc = torch.minimum(torch.maximum(qc, lo), hi)
        W = torch.tensor([1.0, 1.0, 1.0] + [self.rot_weight] * 3, dtype=qc.dtype)
        lam2 = self.damping**2 * torch.eye(6, dtype=qc.dtype)
        it = 0
        while True:
            T, Jac = self._fk_chain(qc, jacobian=True)
            ep = Tt[:, :3, 3] - T[:, :3, 3]
            er = so3_log(Tt[:, :3, :3] @ T[:, :3, :3].transpose(-1, -2))
            pe, re = ep.norm(dim=-1), er.norm(dim=-1)
            active = (pe > pos_tol) | (re > rot_tol)
            if it >= iters or not bool(active.any()):
                return qc, pe, re, it
            e = torch.cat([ep, er], -1) * W
            Jw = Jac * W[:, None]
            A = Jw @ Jw.transpose(-1, -2) + lam2
            dq = (Jw.transpose(-1, -2) @ torch.linalg.solve(A, e[..., None])).squeeze(-1)
            n = dq.norm(dim=-1, keepdim=True)
            dq = dq * torch.clamp(self.max_step / n.clamp(min=1e-12), max=1.0)
            dq = dq * active[:, None]
            qc = torch.minimum(torch.maximum(qc + dq, lo), hi)
            it += 1


__all__ = ["IKResult", "IKSolver"]
