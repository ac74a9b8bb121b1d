"""Matplotlib views of a plan (top-down): scene, goal, candidate and chosen end-effector paths,
predicted and executed object paths. Conventions: world frame, metres, x forward, y left."""

from __future__ import annotations

import numpy as np


def plot_plan_topdown(ax, points, goal, result, *, executed=None, title: str | None = None):
    """Draw a :class:`pwkit.plan.PlanResult` on a matplotlib axis, looking down the z axis.

    Args:
        ax: a matplotlib ``Axes``.
        points: (N, 3) scene points.
        goal: the :class:`pwkit.plan.PointGoal` (its points red, goals green).
        result: the plan (``result.candidates`` drawn when present, shaded by MPPI weight).
        executed: optional (T, 3) object-centre positions observed while executing.
    """
    pts = np.asarray(points)
    idx = np.asarray(goal.indices)
    ax.scatter(pts[:, 1], pts[:, 0], s=1, c="0.8", label="scene points")
    cands = result.candidates
    if cands:
        w = cands["weight"].numpy()
        w = w / max(w.max(), 1e-12)
        for k in range(len(w)):
            ee = cands["ee"][k].numpy()
            obj = cands["flows"][k][:, idx].mean(1).numpy()
            ax.plot(ee[:, 1], ee[:, 0], color="tab:blue", alpha=0.15 + 0.6 * w[k], lw=0.8)
            ax.plot(obj[:, 1], obj[:, 0], color="tab:orange", alpha=0.15 + 0.6 * w[k], lw=0.8)
    ee = result.T_ee[:, :3, 3].numpy()
    obj = result.flows[:, idx].mean(1).numpy()
    ax.scatter(pts[idx, 1], pts[idx, 0], s=4, c="tab:red", label="target points")
    ax.scatter(goal.goals[:, 1], goal.goals[:, 0], s=4, c="tab:green", label="goal")
    ax.plot(ee[:, 1], ee[:, 0], color="navy", lw=2.5, label="chosen end-effector path")
    ax.plot(obj[:, 1], obj[:, 0], color="darkorange", lw=2.5, label="predicted object path")
    if executed is not None:
        ex = np.asarray(executed)
        ax.plot(ex[:, 1], ex[:, 0], "k--", lw=2, label="executed object path")
    c = pts[idx].mean(0)
    ax.set_xlim(c[1] + 0.2, c[1] - 0.2)  # y to the left, as seen from behind the robot
    ax.set_ylim(c[0] - 0.2, c[0] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m)")
    ax.set_ylabel("x (m)")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    return ax


__all__ = ["plot_plan_topdown"]
