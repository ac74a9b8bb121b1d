"""Embodiments: a URDF with batched forward kinematics and gripper surface points.

Conventions:
    - Joint vectors hold the *actuated* joints (``Embodiment.joint_names``), in radians (metres
      for prismatic joints). Mimic joints are expanded from their driving joint
      (``q_mimic = multiplier * q_driver + offset``) before FK.
    - Link poses are ``T_base_link`` (4x4): points in the link frame map to the robot base frame,
      which is pwkit's world frame.
    - Surface samples are stored in their link's frame; ``robot_flows`` moves them to the base
      frame for every configuration of a trajectory.
"""

from __future__ import annotations

import math
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from pwkit.errors import AssetError, ConfigError, ShapeError, UnknownNameError
from pwkit.robot._fk import TreeFK
from pwkit.robot._surface import allocate_counts, release_link_order, sample_triangles, seed_state

if TYPE_CHECKING:
    import torch

from pwkit.robot._droid import DROID_GRIPPER_TO_FINGER_JOINT


@dataclass(frozen=True)
class Mimic:
    """A joint that follows another: ``q = multiplier * q[driver] + offset``."""

    driver: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class SurfaceSamples:
    """Points sampled on robot meshes, each in the frame of the link that owns it.

    Attributes:
        points: (N, 3) float32, m, link frame of each point.
        normals: (N, 3) float32 unit face normals, link frame.
        link_index: (N,) int64 index into ``link_names`` of the owning link.
        link_names: names of the links that own at least one point.
    """

    points: np.ndarray
    normals: np.ndarray
    link_index: np.ndarray
    link_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def links(self) -> list[str]:
        """The owning link name of every point."""
        return [self.link_names[i] for i in self.link_index]


@dataclass(frozen=True)
class _LinkMesh:
    vertices: np.ndarray  # (V, 3) link frame
    faces: np.ndarray  # (F, 3)
    source: str = ""  # the mesh file (or primitive) it came from

    @property
    def area(self) -> float:
        tri = self.vertices[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1).sum())


def _as_torch(x, *, dtype=None, device=None):
    import torch

    if isinstance(x, torch.Tensor):
        return x.to(dtype=dtype or (x.dtype if x.is_floating_point() else torch.float32),
                    device=device or x.device)  # fmt: skip
    arr = np.asarray(x)
    t = torch.from_numpy(np.ascontiguousarray(arr))
    if not t.is_floating_point():
        t = t.float()
    return t.to(dtype=dtype or t.dtype, device=device)


class Embodiment:
    """A robot (arm + gripper) described by a URDF.

    Build one with :meth:`from_urdf`, or use the built-in DROID setup
    :func:`pwkit.robot.franka_robotiq_2f85`.

    Args:
        urdf_path: the URDF file; mesh paths resolve relative to it.
        mimic: mimic joints as ``{joint: Mimic(driver, multiplier, offset)}``. Defaults to the
            URDF's own ``<mimic>`` tags; pass this for URDFs that lack them.
        gripper_links: links whose meshes make up the gripper (for ``gripper_only`` sampling).
        gripper_root: alternatively, a link whose whole subtree is the gripper.
        name: a display name.
    """

    def __init__(
        self,
        urdf_path: str | Path,
        *,
        mimic: dict[str, Mimic] | None = None,
        gripper_links: list[str] | None = None,
        gripper_root: str | None = None,
        name: str | None = None,
    ) -> None:
        import pytorch_kinematics as pk

        self.urdf_path = Path(urdf_path)
        if not self.urdf_path.is_file():
            raise AssetError(f"URDF not found: {self.urdf_path}")
        self.name = name or self.urdf_path.stem
        text = self.urdf_path.read_bytes()
        try:
            self._xml = ET.fromstring(text)
        except ET.ParseError as e:
            raise AssetError(f"{self.urdf_path}: not valid XML ({e})") from e
        try:
            # pytorch-kinematics' URDF parser prints every attribute it does not model (the
            # Franka joints' friction in <dynamics>); FK needs none of them.
            self._chain = pk.build_chain_from_urdf(_without_dynamics(self._xml))
        except Exception as e:  # pk raises assorted errors on bad URDFs
            raise AssetError(f"{self.urdf_path}: pytorch-kinematics cannot parse it ({e})") from e

        self.all_joint_names: tuple[str, ...] = tuple(self._chain.get_joint_parameter_names())
        self.link_names: tuple[str, ...] = tuple(link.get("name") for link in self._xml.iter("link"))
        self.mimic: dict[str, Mimic] = dict(mimic) if mimic is not None else self._urdf_mimics()
        for j, m in self.mimic.items():
            for name_ in (j, m.driver):
                if name_ not in self.all_joint_names:
                    raise UnknownNameError(
                        f"mimic joint {name_!r} is not a movable joint of {self.urdf_path.name}; "
                        f"movable joints: {list(self.all_joint_names)}"
                    )
        self.joint_names: tuple[str, ...] = tuple(
            j for j in self.all_joint_names if j not in self.mimic
        )
        self._expansion, self._expansion_offset = self._mimic_matrix()
        self._tree = TreeFK(self._xml, self.all_joint_names, source=str(self.urdf_path))
        self._limits = self._joint_limits()

        self._parent_of = {
            j.find("child").get("link"): j.find("parent").get("link") for j in self._xml.iter("joint")
        }
        if gripper_links is not None:
            for link in gripper_links:
                self._check_link(link)
            self.gripper_links: tuple[str, ...] | None = tuple(gripper_links)
        elif gripper_root is not None:
            self._check_link(gripper_root)
            self.gripper_links = tuple(n for n in self.link_names if self._descends(n, gripper_root))
        else:
            self.gripper_links = None

        self._meshes: dict[str, list[_LinkMesh]] | None = None
        self._chains: dict[tuple, object] = {}
        self._lock = threading.Lock()

    # -----------------------------------------------------------------------------------------
    # Construction helpers

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        gripper_links: list[str] | None = None,
        gripper_root: str | None = None,
        mimic: dict[str, Mimic] | None = None,
        name: str | None = None,
    ) -> Embodiment:
        """Load any robot from a URDF (e.g. the official PointWorld Franka + Robotiq URDF)."""
        return cls(path, gripper_links=gripper_links, gripper_root=gripper_root, mimic=mimic,
                   name=name)  # fmt: skip

    def _urdf_mimics(self) -> dict[str, Mimic]:
        out = {}
        for j in self._xml.iter("joint"):
            m = j.find("mimic")
            if m is not None and j.get("type") != "fixed":
                out[j.get("name")] = Mimic(
                    m.get("joint"), float(m.get("multiplier", 1.0)), float(m.get("offset", 0.0))
                )
        # Chains of mimics (a mimics b mimics c) resolve to the root driver.
        for j, m in list(out.items()):
            mult, off, driver = m.multiplier, m.offset, m.driver
            while driver in out:
                nxt = out[driver]
                mult, off, driver = mult * nxt.multiplier, mult * nxt.offset + off, nxt.driver
            out[j] = Mimic(driver, mult, off)
        return out

    def _mimic_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((len(self.all_joint_names), len(self.joint_names)))
        b = np.zeros(len(self.all_joint_names))
        act = {n: i for i, n in enumerate(self.joint_names)}
        for i, n in enumerate(self.all_joint_names):
            if n in self.mimic:
                m = self.mimic[n]
                M[i, act[m.driver]] = m.multiplier
                b[i] = m.offset
            else:
                M[i, act[n]] = 1.0
        return M, b

    def _joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        by_name = {j.get("name"): j for j in self._xml.iter("joint")}
        for n in self.joint_names:
            j = by_name[n]
            lim = j.find("limit")
            if j.get("type") == "continuous" or lim is None:
                lo.append(-math.inf)
                hi.append(math.inf)
            else:
                lo.append(float(lim.get("lower", -math.inf)))
                hi.append(float(lim.get("upper", math.inf)))
        return np.array(lo), np.array(hi)

    def _check_link(self, link: str) -> None:
        if link not in self.link_names:
            raise UnknownNameError(
                f"unknown link {link!r} in {self.urdf_path.name}; links: {list(self.link_names)}"
            )

    def _descends(self, link: str, root: str) -> bool:
        while link is not None:
            if link == root:
                return True
            link = self._parent_of.get(link)
        return False

    # -----------------------------------------------------------------------------------------
    # Joints

    @property
    def num_joints(self) -> int:
        """Number of actuated joints (the last axis of every joint vector)."""
        return len(self.joint_names)

    @property
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) limits of the actuated joints, (J,) each."""
        return self._limits[0].copy(), self._limits[1].copy()

    def _check_q(self, q, name: str = "joint_positions"):
        shape = tuple(q.shape)
        if len(shape) == 0 or shape[-1] != self.num_joints:
            raise ShapeError(
                f"{name}: expected shape (..., {self.num_joints}) for joints "
                f"{list(self.joint_names)}, got {shape}"
            )

    def joint_vector(self, values: dict[str, float]) -> np.ndarray:
        """Build a (J,) joint vector from ``{name: value}``; missing joints are 0."""
        q = np.zeros(self.num_joints)
        for k, v in values.items():
            if k not in self.joint_names:
                hint = " (a mimic joint: set its driver instead)" if k in self.mimic else ""
                raise UnknownNameError(
                    f"unknown joint {k!r}{hint}; actuated joints: {list(self.joint_names)}"
                )
            q[self.joint_names.index(k)] = v
        return q

    def expand_joints(self, q):
        """Actuated joints (..., J) -> every movable joint (..., J_all) in pytorch-kinematics
        order (``all_joint_names``), mimic joints filled from their drivers."""
        self._check_q(q)
        qt = _as_torch(q)
        M = _as_torch(self._expansion, dtype=qt.dtype, device=qt.device)
        b = _as_torch(self._expansion_offset, dtype=qt.dtype, device=qt.device)
        out = qt @ M.T + b
        return out if not isinstance(q, np.ndarray) else out.numpy()

    @staticmethod
    def from_droid_gripper(g):
        """DROID ``gripper_position`` in [0, 1] -> Robotiq ``finger_joint`` in rad (0.725 g)."""
        return g * DROID_GRIPPER_TO_FINGER_JOINT

    @staticmethod
    def to_droid_gripper(finger_joint):
        """Robotiq ``finger_joint`` rad -> DROID ``gripper_position`` in [0, 1]."""
        return finger_joint / DROID_GRIPPER_TO_FINGER_JOINT

    # -----------------------------------------------------------------------------------------
    # Forward kinematics

    def _chain_for(self, dtype, device):
        key = (dtype, str(device))
        with self._lock:
            if key not in self._chains:
                self._chains[key] = self._chain.to(dtype=dtype, device=device)
            return self._chains[key]

    def _fk_rt(self, q, links):
        """(R (M, 3, 3), t (M, 3)) per link for a flat batch q (M, J) torch."""
        return self._tree(self.expand_joints(q), links)

    def fk(self, q, links: list[str] | tuple[str, ...] | None = None, *,
           backend: Literal["tree", "pytorch_kinematics"] = "tree") -> dict[str, torch.Tensor]:
        """Link poses for joint configurations.

        Args:
            q: (..., J) actuated joint positions (numpy or torch; CPU or GPU).
            links: links to compute (default: all).
            backend: ``"tree"`` (pwkit's batched rotation/translation tree, the default) or
                ``"pytorch_kinematics"`` (the same URDF through pytorch-kinematics).

        Returns:
            ``{link: (..., 4, 4) T_base_link}`` as torch tensors on q's device, float32 unless
            q is float64.
        """
        import torch

        self._check_q(q)
        qt = _as_torch(q)
        if qt.dtype != torch.float64:
            qt = qt.float()
        links = tuple(links) if links is not None else self.link_names
        for link in links:
            self._check_link(link)
        lead = qt.shape[:-1]
        flat = qt.reshape(-1, self.num_joints)
        if backend == "pytorch_kinematics":
            chain = self._chain_for(qt.dtype, qt.device)
            tf = chain.forward_kinematics(self.expand_joints(flat),
                                          frame_indices=chain.get_frame_indices(*links))  # fmt: skip
            return {name: tf[name].get_matrix().reshape(*lead, 4, 4) for name in links}
        if backend != "tree":
            raise ConfigError(f"backend: expected 'tree' or 'pytorch_kinematics', got {backend!r}")
        out = {}
        for name, (R, t) in self._fk_rt(flat, links).items():
            T = qt.new_zeros(flat.shape[0], 4, 4)
            T[:, :3, :3] = R
            T[:, :3, 3] = t
            T[:, 3, 3] = 1
            out[name] = T.reshape(*lead, 4, 4)
        return out

    def link_pose(self, q, link: str):
        """``T_base_link`` (..., 4, 4) of one link, same array kind as ``q``."""
        T = self.fk(q, [link])[link]
        return T.numpy() if isinstance(q, np.ndarray) else T

    # -----------------------------------------------------------------------------------------
    # Surface sampling

    def _link_meshes(self, links=None) -> dict[str, list[_LinkMesh]]:
        """Visual meshes of ``links`` (default: all), loaded on first use and cached per link."""
        links = list(self.link_names if links is None else links)
        with self._lock:
            if self._meshes is None:
                self._meshes = {}
            missing = [name for name in links if name not in self._meshes]
            if missing:
                self._meshes.update(_load_visual_meshes(self.urdf_path, missing))
            return {name: self._meshes[name] for name in links}

    def visual_meshes(self, links=None) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
        """The URDF's visual geometry per link, ``{link: [(vertices (V, 3) float64 in the link
        frame, faces (F, 3) int64), ...]}`` (visual origins and scales applied; links without
        visuals map to ``[]``). Loaded on first use and cached (the DROID arm's COLLADA meshes
        take a few seconds)."""
        return {k: [(m.vertices, m.faces) for m in v] for k, v in self._link_meshes(links).items()}

    def sample_surface(
        self,
        n: int = 500,
        *,
        gripper_only: bool = True,
        links: list[str] | None = None,
        seed: int | np.random.Generator | None = 0,
    ) -> SurfaceSamples:
        """Points on the robot's visual meshes, by the released PointWorld sampler's rule.

        Meshes are visited in the release's order (:func:`pwkit.robot._surface.release_link_order`),
        points are allocated per mesh in proportion to its area (the last mesh takes the
        remainder), and one ``RandomState`` draws faces (area-weighted) and barycentric
        coordinates mesh by mesh. With the built-in DROID robot, ``n=500`` and ``seed=42`` this
        reproduces the release's ``presample(500, seed=42)`` exactly.

        Args:
            n: number of points.
            gripper_only: sample only the gripper links (base, knuckles, fingers).
            links: explicit links to sample (overrides ``gripper_only``).
            seed: an int (the release's seed) or a ``numpy.random.Generator`` (an int seed is
                drawn from it); the same seed gives the same points.

        Returns:
            :class:`SurfaceSamples` in link frames, grouped by link in sampling order.
        """
        if not isinstance(n, (int, np.integer)) or n <= 0:
            raise ConfigError(f"n: expected a positive int, got {n!r}")
        if links is not None:
            for link in links:
                self._check_link(link)
            wanted = set(links)
        elif gripper_only:
            if self.gripper_links is None:
                raise ConfigError(
                    f"{self.name}: gripper_only=True but no gripper links are known; build the "
                    "Embodiment with gripper_links=[...] or gripper_root=..., or pass links=[...]"
                )
            wanted = set(self.gripper_links)
        else:
            wanted = set(self.link_names)
        meshes = self._link_meshes(sorted(wanted))
        entries = [(link, m) for link in release_link_order(self._xml) if link in wanted
                   for m in meshes.get(link, ()) if m.area > 0]  # fmt: skip
        if not entries:
            raise AssetError(f"{self.name}: none of the selected links has visual geometry")
        chosen = list(dict.fromkeys(link for link, _ in entries))
        counts = allocate_counts(np.array([m.area for _, m in entries]), int(n))
        rng = seed_state(seed)
        pts, nrm, owner = [], [], []
        for (link, m), count in zip(entries, counts, strict=True):
            if count <= 0:
                continue
            p, nm = sample_triangles(m.vertices[m.faces], int(count), rng)
            pts.append(p)
            nrm.append(nm)
            owner.append(np.full(int(count), chosen.index(link), dtype=np.int64))
        points, normals, link_index = np.concatenate(pts), np.concatenate(nrm), np.concatenate(owner)
        used = np.unique(link_index)
        remap = np.full(len(chosen), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        link_index = remap[link_index]
        # Group points by link (draw order kept within a link): robot_flows then needs no gather.
        group = np.argsort(link_index, kind="stable")
        return SurfaceSamples(
            points=points[group].astype(np.float32),
            normals=normals[group].astype(np.float32),
            link_index=link_index[group],
            link_names=tuple(chosen[i] for i in used.tolist()),
        )

    def robot_flows(
        self,
        joint_positions,
        *,
        samples: SurfaceSamples | None = None,
        n: int = 500,
        seed: int | np.random.Generator | None = 0,
        out=None,
    ):
        """Robot surface points moved through a joint trajectory (the action representation).

        Args:
            joint_positions: (B, T, J) (or any (..., J)) actuated joints, rad; numpy or torch.
            samples: precomputed :class:`SurfaceSamples` (default: ``sample_surface(n, seed)``,
                gripper only).
            n, seed: used when ``samples`` is None.
            out: optional ``(points, normals)`` torch buffers of the output shape to write into
                (saves the allocation when called repeatedly, e.g. inside a planner).

        Returns:
            (points, normals), each (..., N, 3) in the base frame, float32 (float64 in, float64
            out), same array kind and device as the input. Fully batched: one FK call for all
            configurations, one transform per link.
        """
        import torch

        self._check_q(joint_positions)
        if samples is None:
            samples = self.sample_surface(n, seed=seed)
        if not np.all(np.diff(samples.link_index) >= 0):
            # Samples not grouped by link (e.g. supplied from elsewhere): group, then restore.
            order = np.argsort(samples.link_index, kind="stable")
            grouped = SurfaceSamples(samples.points[order], samples.normals[order],
                                     samples.link_index[order], samples.link_names)  # fmt: skip
            points, normals = self.robot_flows(joint_positions, samples=grouped)
            inv = np.argsort(order, kind="stable")
            return points[..., inv, :], normals[..., inv, :]
        is_numpy = isinstance(joint_positions, np.ndarray)
        q = _as_torch(joint_positions)
        if q.dtype != torch.float64:
            q = q.float()
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.num_joints)
        M, N = flat.shape[0], len(samples)
        poses = self._fk_rt(flat, samples.link_names)
        if out is not None:
            points, normals = out
            if tuple(points.shape) != (*lead, N, 3) or tuple(normals.shape) != (*lead, N, 3):
                raise ShapeError(f"out: expected two buffers of shape {(*lead, N, 3)}, got "
                                 f"{tuple(points.shape)} and {tuple(normals.shape)}")  # fmt: skip
        else:
            points, normals = q.new_empty(*lead, N, 3), q.new_empty(*lead, N, 3)
        pts2, nrm2 = points.view(M, N * 3), normals.view(M, N * 3)
        # One GEMM per link writes straight into the output layout (M, n_link * 3):
        # out[m, (n, k)] = sum_(i, j) [R | t][m, i, j] * W[(i, j), (n, k)], W = p_h[n, j] delta(i, k).
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        P = torch.as_tensor(samples.points, dtype=q.dtype, device=q.device)
        Nrm = torch.as_tensor(samples.normals, dtype=q.dtype, device=q.device)
        P_h = torch.cat([P, P.new_ones(N, 1)], 1)
        N_h = torch.cat([Nrm, Nrm.new_zeros(N, 1)], 1)
        starts = np.concatenate([[0], np.cumsum(np.bincount(samples.link_index,
                                                            minlength=len(samples.link_names)))])
        for li, link in enumerate(samples.link_names):
            R, t = poses[link]
            A = torch.cat([R, t.unsqueeze(-1)], dim=-1).reshape(M, 12)
            a, b = int(starts[li]), int(starts[li + 1])
            for src, dst in ((P_h, pts2), (N_h, nrm2)):
                W = torch.einsum("nj,ik->ijnk", src[a:b], eye).reshape(12, (b - a) * 3)
                dst[:, 3 * a : 3 * b].addmm_(A, W, beta=0)
        if is_numpy:
            return points.numpy(), normals.numpy()
        return points, normals

    def __repr__(self) -> str:
        return (
            f"Embodiment({self.name!r}, joints={list(self.joint_names)}, "
            f"mimic={len(self.mimic)}, gripper_links={len(self.gripper_links or ())})"
        )


def _without_dynamics(xml: ET.Element) -> bytes:
    """The URDF without ``<dynamics>`` elements (kinematics only)."""
    import copy

    xml = copy.deepcopy(xml)
    for joint in xml.iter("joint"):
        for dyn in joint.findall("dynamics"):
            joint.remove(dyn)
    return ET.tostring(xml)


def _load_visual_meshes(urdf_path: Path, links: list[str]) -> dict[str, list[_LinkMesh]]:
    """Visual geometry of ``links``, in the link frame (visual origin and scale applied)."""
    import logging

    import trimesh
    import yourdfpy

    # yourdfpy logs every URDF attribute it does not model (e.g. Franka joint friction) as an error.
    log = logging.getLogger("yourdfpy")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False, build_scene_graph=False)
    except Exception as e:
        raise AssetError(f"{urdf_path}: yourdfpy cannot read it ({e})") from e
    finally:
        log.setLevel(level)
    wanted = set(links)
    out: dict[str, list[_LinkMesh]] = {name: [] for name in links}
    for link in urdf.robot.links:
        if link.name not in wanted:
            continue
        items = []
        for vis in link.visuals:
            g = vis.geometry
            origin = vis.origin if vis.origin is not None else np.eye(4)
            if g.mesh is not None:
                fname = Path(g.mesh.filename.replace("package://", ""))
                path = fname if fname.is_absolute() else urdf_path.parent / fname
                if not path.exists():
                    raise AssetError(f"{urdf_path.name}: mesh of link {link.name!r} not found: {path}")
                mesh = trimesh.load(path, force="mesh", process=False)
                scale = np.ones(3) if g.mesh.scale is None else np.broadcast_to(g.mesh.scale, 3)
                verts = np.asarray(mesh.vertices, dtype=np.float64) * scale
                faces = np.asarray(mesh.faces, dtype=np.int64)
            elif g.box is not None:
                mesh = trimesh.creation.box(extents=g.box.size)
                verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            elif g.cylinder is not None:
                mesh = trimesh.creation.cylinder(radius=g.cylinder.radius, height=g.cylinder.length)
                verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            elif g.sphere is not None:
                mesh = trimesh.creation.icosphere(radius=g.sphere.radius)
                verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
            else:
                continue
            verts = verts @ origin[:3, :3].T + origin[:3, 3]
            items.append(_LinkMesh(vertices=verts, faces=faces, source=str(g.mesh.filename) if g.mesh is not None else "primitive"))
        out[link.name] = items
    return out
