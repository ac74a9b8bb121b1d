"""The released PointWorld robot-surface sampling rule, written from what the release documents.

The official sampler (NVlabs/PointWorld ``RobotSampler.presample``, real-robot mode) draws the
robot points once per run:

1. Visual meshes are taken at the zero configuration in the order urdfpy's visual FK yields
   them: links in *reverse topological order* of the child -> parent graph (roots first), each
   link's visuals in file order. :func:`release_link_order` reproduces that order: topological
   generations of the child -> parent graph (generation 0 = links without children, in URDF
   order; a parent joins the next generation once its last child was processed), concatenated
   and reversed.
2. Points are allocated per mesh by area: ``max(1, int(n * (area / total)))`` for every mesh but
   the last, which gets the remainder (so the total is exactly ``n``).
3. One ``numpy.random.RandomState(seed % (2**32 - 1))`` serves all meshes in that order; per
   mesh, faces are drawn with ``rng.choice(F, count, p=face_area / mesh_area)``, then
   ``rng.random((count, 2))`` barycentric coordinates, reflected where ``r1 + r2 > 1``; the
   point is ``(1 - r1 - r2) a + r1 b + r2 c`` and the normal the unit face normal.

The golden fixture ``pipeline.pt`` (``robot_surface_samples``) is reproduced exactly by this rule
(``tests/robot/test_released_robot.py``). Note: the release's current source sorts the meshes by
a name before allocating; the checkpoints' fixture was made without that sort (its remainder
goes to the last mesh in FK order), and pwkit follows the fixture.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np


def release_link_order(xml: ET.Element) -> list[str]:
    """Links in the order the release's visual FK visits them (see the module docstring)."""
    links = [link.get("name") for link in xml.iter("link")]
    parent = {j.find("child").get("link"): j.find("parent").get("link") for j in xml.iter("joint")}
    pending = {name: 0 for name in links}
    for par in parent.values():
        if par in pending:
            pending[par] += 1
    generation = [name for name in links if pending[name] == 0]
    topo: list[str] = []
    while generation:
        topo.extend(generation)
        nxt = []
        for name in generation:
            par = parent.get(name)
            if par is not None and par in pending:
                pending[par] -= 1
                if pending[par] == 0:
                    nxt.append(par)
        generation = nxt
    return topo[::-1]


def allocate_counts(areas: np.ndarray, n: int) -> np.ndarray:
    """Points per mesh: ``max(1, int(n * (a / total)))``, the last mesh gets the remainder."""
    total = sum(float(a) for a in areas)  # left to right, as the release sums
    counts = [max(1, int(n * (float(a) / total))) for a in areas[:-1]]
    counts.append(int(n) - sum(counts))
    return np.asarray(counts, dtype=np.int64)


def seed_state(seed) -> np.random.RandomState:
    """The release's ``RandomState(seed % (2**32 - 1))``; a Generator gives a derived int seed."""
    if isinstance(seed, np.random.Generator):
        seed = int(seed.integers(2**32 - 1))
    return np.random.RandomState(None if seed is None else int(seed) % (2**32 - 1))


def sample_triangles(tri: np.ndarray, count: int, rng: np.random.RandomState):
    """``count`` area-weighted points and unit face normals on one mesh's triangles (F, 3, 3)."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=-1)
    face = rng.choice(len(tri), size=int(count), p=area2 / area2.sum())
    r = rng.random((int(count), 2))
    over = r.sum(axis=1) > 1.0
    r[over] = 1.0 - r[over]
    u, v = r[:, :1], r[:, 1:]
    t = tri[face]
    points = (1.0 - u - v) * t[:, 0] + u * t[:, 1] + v * t[:, 2]
    normals = cross[face] / np.where(area2[face] > 0, area2[face], 1.0)[:, None]
    return points, normals
