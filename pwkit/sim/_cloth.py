"""Cloth objects for the tabletop scene: a MuJoCo flex grid (``mjs_makeFlex``, dim 2) lying flat.

A cloth :class:`pwkit.sim.ObjectSpec` (``kind="cloth"``, ``size = (half_x, half_y)`` in m,
``xy`` its centre, ``yaw`` about z) becomes a static parent body named after the object and a
2D flex grid of ``nx x ny`` vertex bodies ``<name>_<i>`` (``i = ix * ny + iy``, three slide
joints each) whose edges are held by MuJoCo's flex edge equality constraints (the cheapest stable
cloth in MuJoCo 4.1: flex elasticity is not implicit under ``implicitfast``). The flex collides
with the robot and objects (contact friction ``ObjectSpec.friction``); with the table it touches
only through one small sphere per vertex body (friction :data:`CLOTH_TABLE_FRICTION`), which
gives one contact per vertex instead of one per element corner (3x fewer constraint rows).
For that the table top's ``contype`` becomes 4 (its ``conaffinity`` stays 1, so every other
contact with the table is unchanged).

Conventions: world = robot base, metres; the table top is z = 0; vertex positions are the vertex
bodies' world positions (they rest at z = :data:`CLOTH_RADIUS`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pwkit.errors import ConfigError
from pwkit.sim._backend import import_mujoco

if TYPE_CHECKING:  # pragma: no cover
    from pwkit.sim._scene import ObjectSpec

#: Target vertex spacing, m (a 20 cm square cloth gets 6 x 6 vertices). Physics cost grows with
#: the vertex count (3 dofs each): dragged by the gripper at the oracle's 1/150 s step, 8 x 8
#: cost ~1.5-2x what 6 x 6 does (benchmarks/bench_cloth.py).
CLOTH_SPACING = 0.04
#: Half thickness of the flex (collision and rendering radius), m.
CLOTH_RADIUS = 0.003
#: Tool-frame height that presses the closed fingertips (1.27 cm below the tool frame) onto a
#: cloth, m: 1.1-1.5 cm drags it (~93 % of the gripper's motion), 1.8 cm barely touches it, 0.9 cm
#: digs the fingers into the table so that the cloth slips out from under them.
CLOTH_PRESS_Z = 0.014
#: Friction between the cloth's vertex spheres and the table (they take precedence).
CLOTH_TABLE_FRICTION = 0.4
#: Collision bits: flex (contype 2, conaffinity 1) meets everything but the table; the vertex
#: spheres (8, 4) meet only the table (its contype is set to 4).
_FLEX_BITS = (2, 1)
_SPHERE_BITS = (8, 4)
_TABLE_CONTYPE = 4


def cloth_grid_shape(size: tuple[float, ...]) -> tuple[int, int]:
    """Vertex counts ``(nx, ny)`` of a cloth with half extents ``size = (half_x, half_y)``, m."""
    if len(size) != 2 or min(size) <= 0:
        raise ConfigError(f"cloth size: expected (half_x, half_y) > 0 m, got {size!r}")
    return tuple(max(3, int(round(2 * h / CLOTH_SPACING)) + 1) for h in size)  # type: ignore[return-value]


def _cloth_material(spec, o: ObjectSpec) -> str:
    from pwkit.sim._scene import _add_speckle_material

    mat = _add_speckle_material(spec, o.name, o.rgba, cube=False, repeat=(1.0, 1.0))
    spec.material(mat).texuniform = False  # texture coordinates span the cloth once
    return mat


def add_cloth(spec, o: ObjectSpec) -> None:
    """Add cloth ``o`` to ``spec`` (an ``mujoco.MjSpec`` holding a ``table_top`` geom).

    The cloth's mass ``o.mass`` (kg) is shared equally by its vertices.
    """
    mujoco = import_mujoco()

    if o.kind != "cloth":
        raise ConfigError(f"add_cloth: object {o.name!r} is a {o.kind!r}, not a 'cloth'")
    nx, ny = cloth_grid_shape(o.size)
    sx, sy = 2 * o.size[0] / (nx - 1), 2 * o.size[1] / (ny - 1)
    parent = spec.worldbody.add_body()
    parent.name = o.name
    parent.pos = [o.xy[0], o.xy[1], CLOTH_RADIUS + 0.0005]
    parent.quat = [math.cos(o.yaw / 2), 0.0, 0.0, math.sin(o.yaw / 2)]
    flex = parent.make_flex(o.name, type="grid", dim=2, count=[nx, ny, 1], spacing=[sx, sy, sx],
                            radius=CLOTH_RADIUS, mass=o.mass, equality=1)  # fmt: skip
    flex.selfcollide = mujoco.mjtFlexSelf.mjFLEXSELF_NONE
    flex.contype, flex.conaffinity = _FLEX_BITS
    flex.condim = 3
    flex.priority = 1
    flex.friction = [o.friction, 0.005, 0.0001]
    flex.material = _cloth_material(spec, o)
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")  # vertex i = ix * ny + iy
    flex.texcoord = np.stack([ix.ravel() / (nx - 1), iy.ravel() / (ny - 1)], 1).ravel().tolist()
    for i in range(nx * ny):
        g = spec.body(f"{o.name}_{i}").add_geom()
        g.name = f"{o.name}_{i}_contact"
        g.type = mujoco.mjtGeom.mjGEOM_SPHERE
        g.size = [CLOTH_RADIUS, 0.0, 0.0]
        g.contype, g.conaffinity = _SPHERE_BITS
        g.priority = 2
        g.condim = 3
        g.friction = [CLOTH_TABLE_FRICTION, 0.005, 0.0001]
        g.mass = 0.0
        g.group = 4  # not drawn by default
        g.rgba = [0.0, 0.0, 0.0, 0.0]
    table = spec.geom("table_top")
    if table is None:
        raise ConfigError("add_cloth: the spec has no 'table_top' geom for the cloth to lie on")
    table.contype = _TABLE_CONTYPE


def flex_id(model, name: str) -> int:
    """Flex id of cloth ``name`` in a compiled model."""
    mujoco = import_mujoco()

    f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, name)
    if f < 0:
        names = [model.flex(i).name for i in range(model.nflex)]
        raise ConfigError(f"no cloth flex {name!r} in the model; flexes: {names}")
    return int(f)


def cloth_vertex_bodies(model, name: str) -> np.ndarray:
    """Body ids (nv,) int64 of cloth ``name``'s vertices, in flex vertex order."""
    f = flex_id(model, name)
    a, n = int(model.flex_vertadr[f]), int(model.flex_vertnum[f])
    return np.asarray(model.flex_vertbodyid[a : a + n], dtype=np.int64)


def cloth_triangles(model, name: str) -> np.ndarray:
    """Triangles (ne, 3) int64 of cloth ``name``: indices into its vertices."""
    f = flex_id(model, name)
    a, n = int(model.flex_elemdataadr[f]), int(model.flex_elemnum[f])
    return np.asarray(model.flex_elem[a : a + 3 * n], dtype=np.int64).reshape(n, 3)


def nearest_vertex_bodies(
    points: np.ndarray, vertices: np.ndarray, bodies: np.ndarray
) -> np.ndarray:
    """Body id (N,) of the vertex nearest to each point.

    Args:
        points: (N, 3) m, world.
        vertices: (V, 3) vertex positions, m, world.
        bodies: (V,) body id of each vertex.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    d2 = ((points[:, None, :] - vertices[None, :, :]) ** 2).sum(-1)  # (N, V); V is ~100
    return np.asarray(bodies, dtype=np.int64)[np.argmin(d2, axis=1)]


def flex_pixel_bodies(flex: np.ndarray, depth: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
                      model, data) -> np.ndarray:  # fmt: skip
    """Body ids of flex pixels: each gets the body of the nearest vertex of its flex.

    MuJoCo's segmentation render labels a flex pixel with the flex (``mjOBJ_FLEX`` and its id),
    not a body; this turns it into the vertex body that a rigid-per-body consumer (point labels,
    the planner's oracle) should carry the point with.

    Args:
        flex: (H, W) int flex id per pixel, -1 where no flex is seen.
        depth: (H, W) rendered depth along the optical axis, m (unclipped).
        K: (3, 3) intrinsics; T_cam_world: (4, 4) world-to-camera (OpenCV axes).
        model, data: the MuJoCo model and data the image was rendered from.

    Returns:
        (H, W) int32 body ids, -1 where ``flex`` is -1.
    """
    out = np.full(flex.shape, -1, dtype=np.int32)
    v, u = np.nonzero(flex >= 0)
    if len(v) == 0:
        return out
    z = np.asarray(depth, dtype=np.float64)[v, u]
    p_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
    p_w = (p_cam - t) @ R  # R^T (p - t), row-wise
    ids = flex[v, u]
    for f in np.unique(ids):
        sel = ids == f
        a, n = int(model.flex_vertadr[f]), int(model.flex_vertnum[f])
        bodies = model.flex_vertbodyid[a : a + n]
        out[v[sel], u[sel]] = nearest_vertex_bodies(p_w[sel], data.xpos[bodies], bodies)
    return out


def barycentric_on_mesh(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray):
    """Attach each point to its closest triangle of a mesh.

    Args:
        points: (N, 3) m.
        vertices: (V, 3) m.
        triangles: (E, 3) vertex indices.

    Returns:
        ``(tri, w, h)``: triangle index (N,), barycentric weights (N, 3) of the point's foot on
        that triangle's plane (clipped to the triangle, renormalised), and the signed offset
        (N,) m of the point along the triangle's unit normal. :func:`mesh_points` rebuilds the
        points from them on a moved mesh.
    """
    P = np.asarray(points, dtype=np.float64)
    A, B, C = (np.asarray(vertices, dtype=np.float64)[triangles[:, k]] for k in range(3))  # (E, 3)
    n = np.cross(B - A, C - A)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    # Closest triangle by distance to its clipped barycentric foot point, all (N, E) at once.
    e0, e1 = B - A, C - A
    d00, d01, d11 = (e0 * e0).sum(-1), (e0 * e1).sum(-1), (e1 * e1).sum(-1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-18)
    r = P[:, None, :] - A[None]  # (N, E, 3)
    d20, d21 = (r * e0[None]).sum(-1), (r * e1[None]).sum(-1)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - v - w, v, w], axis=-1).clip(0.0, None)
    bary /= np.maximum(bary.sum(-1, keepdims=True), 1e-12)
    foot = bary[..., 0:1] * A[None] + bary[..., 1:2] * B[None] + bary[..., 2:3] * C[None]
    tri = np.argmin(((P[:, None, :] - foot) ** 2).sum(-1), axis=1)
    rows = np.arange(len(P))
    wk = bary[rows, tri]
    h = ((P - foot[rows, tri]) * n[tri]).sum(-1)
    return tri.astype(np.int64), wk, h


def mesh_points(vertices: np.ndarray, triangles: np.ndarray, tri: np.ndarray, w: np.ndarray,
                h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Points (..., N, 3) and unit normals (..., N, 3) from :func:`barycentric_on_mesh` on a
    mesh whose vertices (..., V, 3) moved (leading batch dims allowed, e.g. frames)."""
    V = np.asarray(vertices, dtype=np.float64)
    A, B, C = (V[..., triangles[tri, k], :] for k in range(3))  # (..., N, 3)
    n = np.cross(B - A, C - A)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    p = w[:, 0:1] * A + w[:, 1:2] * B + w[:, 2:3] * C + h[:, None] * n
    return p, n


__all__ = [
    "CLOTH_PRESS_Z",
    "CLOTH_RADIUS",
    "CLOTH_SPACING",
    "CLOTH_TABLE_FRICTION",
    "add_cloth",
    "barycentric_on_mesh",
    "cloth_grid_shape",
    "cloth_triangles",
    "cloth_vertex_bodies",
    "flex_id",
    "flex_pixel_bodies",
    "mesh_points",
    "nearest_vertex_bodies",
]
