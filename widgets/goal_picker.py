"""GoalPicker: pick object points and their goals in a live 3D view, plan, execute.

A viser server on 127.0.0.1 (background threads, nothing blocks) shows the scene points; the
notebook embeds it as an IFrame. The view selects goals and previews plans; it cannot move the
arm. viser's websocket accepts any client from any origin, without authentication, so nothing
that moves the robot is reachable through it: the command that executes comes through the
Jupyter kernel only, as the **Execute** button of :attr:`GoalPicker.controls` (ipywidgets,
displayed under the view by ``show()``) or the Python call ``picker.execute()``. In the view:

- **click** an object: the scene point nearest the click ray is found (points themselves take no
  clicks in viser), and the object it belongs to (its ``labels`` segment, else the ``segmenter``'s
  mask, e.g. SAM2 on the camera images, else the points connected to it within ``grow_radius``)
  becomes a new goal group;
- **shift + drag** a rectangle: the points inside it become a new group;
- **drag the gizmo** of a group (or type its "goal offset" in the panel) to place the group's goal;
- buttons **Plan** (calls your ``planner`` in a worker thread; the predicted flows are drawn),
  **Stop** (cancels a running plan after its current iteration, and the driver's ``stop()``: it
  only ever holds the arm still) and **Reset**.

In the notebook, under the view: **Plan** (the same, in a worker thread, so the kernel and the
view stay live), a progress bar (one step per MPPI iteration), **Execute** (runs the previewed
plan on your ``driver`` or ``executor``), **Stop** and the status (with the plan time). Execute
refuses a plan whose goals changed after it was made (press
Plan again). Callbacks registered with ``on_change`` / ``on_plan`` run for events from any viser
client: never execute from them.

Everything is readable and settable from Python (``value``, ``add_group``, ``set_goal``,
``plan()``, ``plan(background=True)`` + ``wait_plan()``, ``execute()``), so SMOKE runs and
tests drive it without a mouse. The picking math
lives in :mod:`pwkit.control` (``nearest_point_to_ray``, ``points_in_rect``, ``grow_region``).

Conventions: points (N, 3) m in the world (= robot base) frame; goals are rigid motions of a
group about its centroid (:class:`pwkit.control.GoalGroup`); viser's wxyz quaternions are
converted here only.
"""

from __future__ import annotations

import contextlib
import html as _html
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pwkit.control import (
    GoalGroup,
    camera_matrix_from_viser,
    grow_region,
    nearest_point_to_ray,
    points_in_rect,
)
from pwkit.errors import ConfigError, ShapeError

GROUP_COLORS = np.array(
    [[255, 200, 0], [0, 200, 255], [120, 255, 80], [255, 90, 200], [255, 140, 40], [160, 120, 255]], np.uint8
)
ROLLOUT_COLOR = (255, 60, 60)
GRIPPER_PATH_COLOR = (40, 40, 40)


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _quiet_viser():
    """Silence rich's console for a moment: viser prints its address banner on start and
    "Server stopped" on stop through rich even with ``verbose=False`` (a notebook shows both)."""
    try:
        import rich
    except ImportError:  # pragma: no cover - viser depends on rich
        yield
        return
    console = rich.get_console()
    quiet = console.quiet
    console.quiet = True
    try:
        yield
    finally:
        console.quiet = quiet


def _get(result: Any, name: str):
    if result is None:
        return None
    if isinstance(result, dict):
        return result.get(name)
    return getattr(result, name, None)


def _same_groups(a: list[GoalGroup] | None, b: list[GoalGroup]) -> bool:
    if a is None or len(a) != len(b):
        return False
    return all(
        np.array_equal(x.indices, y.indices) and np.allclose(x.translation, y.translation, atol=1e-9)
        and np.allclose(x.rotation, y.rotation, atol=1e-9)
        for x, y in zip(a, b, strict=True)
    )  # fmt: skip


def _R_to_wxyz(R: np.ndarray) -> np.ndarray:
    from pwkit.geometry import matrix_to_quat

    x, y, z, w = matrix_to_quat(np.asarray(R, float))
    return np.array([w, x, y, z])


def _wxyz_to_R(wxyz) -> np.ndarray:
    from pwkit.geometry import quat_to_matrix

    w, x, y, z = np.asarray(wxyz, float)
    return quat_to_matrix(np.array([x, y, z, w]))


class GoalPicker:
    """A live goal-picking view (see the module docstring).

    Args:
        points: (N, 3) scene points, m, world frame.
        colors: (N, 3) uint8 colours (default grey).
        labels: (N,) int segment ids; a click selects the clicked point's whole segment
            (negative ids: not selectable). Without labels, clicks grow a region.
        planner: ``planner(points (N, 3), groups: list[GoalGroup]) -> result``; ``result`` (an
            object or dict) may carry ``predicted_points`` (T, N, 3), or ``flows`` (1 + T, M, 3)
            over any point set (e.g. the world model's own; step 0 the start), ``robot_points``
            (T, R, 3), ``ee_plan`` (T, 7) with ``gripper`` (T,), or ``joint_plan`` (T, 7|8). A
            planner with the attribute ``supports_progress = True`` is called with
            ``progress=fn``: it calls ``fn(iteration, total)`` after each iteration and stops
            when that returns True (the Stop buttons); :func:`mppi_callback` does.
        driver: a connected ``pwkit.control.FrankaDriver``; Execute (kernel side only) runs the
            result's ``ee_plan`` (or ``joint_plan``) on it.
        executor: instead of ``driver``, ``executor(result) -> report``.
        ignore_below_z: points below this height (m) are never picked (e.g. the table top).
        grow_radius: neighbour distance (m) for region growing.
        segmenter: ``segmenter(points, seed, pickable) -> indices | None`` for clicks without
            ``labels`` (e.g. :class:`pwkit.control.ClickSegmenter`: SAM2 on the camera images);
            None, or a None result, grows a region.
        point_size: drawn point size, m.
        camera: initial view ``(position (3,), look_at (3,))`` in world coordinates, z up.
        host: bind address (127.0.0.1: this machine only). port: default a free one.
    """

    def __init__(
        self,
        points,
        colors=None,
        *,
        labels=None,
        planner: Callable[[np.ndarray, list[GoalGroup]], Any] | None = None,
        driver=None,
        executor: Callable[[Any], Any] | None = None,
        ignore_below_z: float | None = None,
        grow_radius: float = 0.02,
        segmenter: Callable[..., Any] | None = None,
        point_size: float = 0.006,
        camera: tuple[Any, Any] | None = ((1.25, 0.0, 0.75), (0.5, 0.0, 0.05)),
        host: str = "127.0.0.1",
        port: int | None = None,
    ) -> None:
        import viser

        if driver is not None and executor is not None:
            raise ConfigError("GoalPicker: pass driver or executor, not both")
        self._lock = threading.RLock()
        self.planner, self.driver, self.executor = planner, driver, executor
        self.ignore_below_z, self.grow_radius, self.point_size = ignore_below_z, float(grow_radius), float(point_size)
        self.segmenter = segmenter
        self._cancel = threading.Event()
        self.stopped_plan = False
        self._progress_widget: Any = None
        self._groups: list[GoalGroup] = []
        self._callbacks: list[Callable[[list[GoalGroup]], None]] = []
        self._plan_callbacks: list[Callable[[Any], None]] = []
        self._exec_callbacks: list[Callable[[Any], None]] = []
        self._nodes: dict[str, Any] = {}
        self._gizmos: list[Any] = []
        self.last_plan: Any = None
        self._plan_groups: list[GoalGroup] | None = None
        self._controls: Any = None
        self.last_report: Any = None
        self.last_error: BaseException | None = None
        self.timings: dict[str, float] = {}
        self._busy = threading.Event()
        self.host = host
        self.port = int(port or _free_port(host))
        with _quiet_viser():
            self.server = viser.ViserServer(host=host, port=self.port, verbose=False)
        self.server.scene.set_up_direction("+z")
        if camera is not None:
            self.server.initial_camera.position = tuple(map(float, camera[0]))
            self.server.initial_camera.look_at = tuple(map(float, camera[1]))
            self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.set_points(points, colors, labels=labels)
        self._build_gui()
        self.server.scene.on_click()(self._on_click)
        self.server.scene.on_rect_select(modifier="shift")(self._on_rect)

    # -- scene -------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """Address of the live view."""
        return f"http://{self.host}:{self.port}"

    @property
    def points(self) -> np.ndarray:
        """(N, 3) the scene points."""
        return self._points.copy()

    def set_points(self, points, colors=None, *, labels=None) -> None:
        """Replace the scene points (e.g. after executing, from a new observation). Groups are
        kept only if their indices still fit."""
        p = np.asarray(points, dtype=np.float32)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ShapeError(f"points: expected shape (N, 3) with N > 0, got {p.shape}")
        c = np.full((len(p), 3), 160, np.uint8) if colors is None else np.asarray(colors)
        if c.shape != (len(p), 3):
            raise ShapeError(f"colors: expected shape ({len(p)}, 3), got {c.shape}")
        if c.dtype != np.uint8:
            c = (np.clip(c, 0, 1) * 255).astype(np.uint8) if c.max() <= 1.0 else c.astype(np.uint8)
        lab = None if labels is None else np.asarray(labels).reshape(-1)
        if lab is not None and lab.shape != (len(p),):
            raise ShapeError(f"labels: expected shape ({len(p)},), got {lab.shape}")
        with self._lock:
            self._points, self._colors, self._labels = p, c, lab
            self.server.scene.add_point_cloud("/scene/points", p, c, point_size=self.point_size, point_shape="rounded")
            self._groups = [g for g in self._groups if g.indices.max() < len(p)]
            self._redraw_groups()

    def _pickable(self) -> np.ndarray:
        m = np.ones(len(self._points), bool)
        if self.ignore_below_z is not None:
            m &= self._points[:, 2] >= self.ignore_below_z
        if self._labels is not None:
            m &= self._labels >= 0
        return m

    # -- selection and goals (Python side) ---------------------------------------------------
    @property
    def value(self) -> list[GoalGroup]:
        """The goal groups (copies): point indices and goal motion of each."""
        with self._lock:
            return [GoalGroup(g.indices.copy(), g.translation.copy(), g.rotation.copy()) for g in self._groups]

    @value.setter
    def value(self, groups: list[GoalGroup]) -> None:
        with self._lock:
            self._groups = [GoalGroup(g.indices, g.translation, g.rotation) for g in groups]
            self._redraw_groups()
        self._changed()

    @property
    def selection(self) -> np.ndarray:
        """Indices of every selected point (all groups), sorted."""
        with self._lock:
            if not self._groups:
                return np.zeros(0, np.int64)
            return np.unique(np.concatenate([g.indices for g in self._groups]))

    def add_group(self, indices, *, translation=(0.0, 0.0, 0.0), rotation=None) -> int:
        """Add a goal group of point ``indices``; returns its number."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self._points)):
            raise ShapeError(f"indices: expected values in [0, {len(self._points)}), got {idx.min()}..{idx.max()}")
        g = GoalGroup(idx, translation, np.eye(3) if rotation is None else rotation)
        with self._lock:
            self._groups.append(g)
            self._redraw_groups()
            n = len(self._groups) - 1
        self._changed()
        return n

    def set_goal(self, group: int, translation, rotation=None) -> None:
        """Set group ``group``'s goal: centroid displacement (3,) m and optional rotation (3, 3)."""
        with self._lock:
            if not 0 <= group < len(self._groups):
                raise ConfigError(f"group {group!r} unknown; there are {len(self._groups)} groups")
            g = self._groups[group]
            g.translation = np.asarray(translation, float).reshape(3)
            if rotation is not None:
                g.rotation = np.asarray(rotation, float).reshape(3, 3)
            self._redraw_groups()
        self._changed()

    def goal_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(indices (M,), goals (M, 3))`` of all groups (a planner's task input)."""
        from pwkit.control import goal_points

        return goal_points(self._points, self.value)

    def reset(self) -> None:
        """Clear all groups, the plan and the drawn rollout."""
        with self._lock:
            self._groups = []
            self.last_plan = None
            self._plan_groups = None
            self._remove("rollout", "rollout_robot", "rollout_gripper")
            self._redraw_groups()
            self._status("cleared")
        self._changed()

    def on_change(self, fn: Callable[[list[GoalGroup]], None]) -> Callable[[list[GoalGroup]], None]:
        """Call ``fn(groups)`` whenever the groups or goals change. Returns ``fn``."""
        self._callbacks.append(fn)
        return fn

    def on_plan(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """Call ``fn(result)`` after each successful plan. Returns ``fn``."""
        self._plan_callbacks.append(fn)
        return fn

    def on_execute(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """Call ``fn(report)`` after each execution. Returns ``fn``."""
        self._exec_callbacks.append(fn)
        return fn

    def _changed(self) -> None:
        groups = self.value
        for fn in list(self._callbacks):
            fn(groups)

    # -- plan / execute ----------------------------------------------------------------------
    def plan(self, *, background: bool = False):
        """Call the planner on the current groups, draw its predicted flows, return the result.

        With ``background=True`` the plan runs in a worker thread (as the Plan buttons do) and
        this returns None at once: the kernel stays free, so the view, the progress bar and
        Stop stay live; :meth:`wait_plan` returns the result (or raises the planner's error)."""
        if self.planner is None:
            raise ConfigError("GoalPicker.plan(): no planner; pass planner=fn(points, groups)")
        groups = self.value
        if not groups:
            raise ConfigError("GoalPicker.plan(): nothing selected; click an object or call add_group()")
        if background:
            if self._busy.is_set():
                raise ConfigError("GoalPicker.plan(): a plan or execution is running; wait_plan() / "
                                  "wait_idle(), or press Stop, then plan again")  # fmt: skip
            self._guarded(self.plan)
            return None
        self._cancel.clear()
        self.stopped_plan = False
        self.timings["plan_start"] = time.perf_counter()
        self._progress(0, None)
        self._status("planning ...")
        if getattr(self.planner, "supports_progress", False):
            result = self.planner(self.points, groups, progress=self._plan_progress)
        else:
            result = self.planner(self.points, groups)
        self.timings["plan_end"] = time.perf_counter()
        with self._lock:
            self._draw_rollout(result)  # drawn before last_plan says the plan is there
            self._plan_groups = groups
            self.last_plan = result
        took = self.timings["plan_end"] - self.timings["plan_start"]
        self.stopped_plan = self._cancel.is_set()
        self._status(f"planned in {took:.1f} s" + (" (stopped early: the best plan so far)" if self.stopped_plan else "")
                     + "; the predicted flows are drawn (red): Execute under the view runs it")  # fmt: skip
        for fn in list(self._plan_callbacks):
            fn(result)
        return result

    def _plan_progress(self, iteration: int, total: int) -> bool:
        """A planner's per-iteration report: update the progress; True asks it to stop."""
        self._progress(iteration + 1, total)
        self._status(f"planning: iteration {iteration + 1} / {total}, "
                     f"{time.perf_counter() - self.timings['plan_start']:.1f} s")  # fmt: skip
        return self._cancel.is_set()

    def _progress(self, done: int, total: int | None) -> None:
        bar = self._progress_widget
        if bar is not None:
            if total is not None:
                bar.max = max(1, int(total))
            bar.value = min(int(done), bar.max)

    def wait_plan(self, timeout: float = 600.0):
        """Wait for a plan started with ``plan(background=True)`` (or a Plan button) and return
        it; re-raises the planner's error."""
        self.wait_idle(timeout)
        if self.last_error is not None:
            raise self.last_error
        if self.last_plan is None:
            raise ConfigError("GoalPicker.wait_plan(): no plan was made; call plan(background=True) first")
        return self.last_plan

    def execute(self):
        """Run the last plan (``driver`` or ``executor``); returns the execution report.

        Reachable only from the kernel (this call, or the Execute button of :attr:`controls`),
        never from the viser page. Refuses a plan whose goals changed after it was made."""
        with self._lock:
            result, planned_for = self.last_plan, self._plan_groups
            if result is not None and not _same_groups(planned_for, self._groups):
                raise ConfigError("GoalPicker.execute(): the goals changed after the last plan; "
                                  "press Plan (or call plan()) again, then execute")  # fmt: skip
        if result is None:
            raise ConfigError("GoalPicker.execute(): no plan yet; press Plan or call plan()")
        self._status("executing ...")
        self.timings["execute_start"] = time.perf_counter()
        if self.executor is not None:
            report = self.executor(result)
        elif self.driver is not None:
            ee, joints = _get(result, "ee_plan"), _get(result, "joint_plan")
            if joints is not None:  # a planner's joint targets run as they are: no second IK
                report = self.driver.execute_joint_plan(joints)
            elif ee is not None:
                report = self.driver.execute_ee_plan(ee, gripper=_get(result, "gripper"))
            else:
                raise ConfigError("GoalPicker.execute(): the plan has neither ee_plan nor joint_plan")
        else:
            raise ConfigError("GoalPicker.execute(): no driver or executor given")
        self.timings["execute_end"] = time.perf_counter()
        self.last_report = report
        self._status("executed")
        for fn in list(self._exec_callbacks):
            fn(report)
        return report

    def stop(self) -> None:
        """Stop: a running plan ends after its current iteration (keeping the best plan so far),
        and a running execution stops (the driver's ``stop()``, which only holds the arm)."""
        self._cancel.set()
        if self.driver is not None:
            self.driver.stop()
        self._status("stopped")

    def _guarded(self, fn: Callable[[], Any]) -> None:
        """Run a button's action in a worker thread (so Stop and the view stay responsive),
        one at a time, keeping its error for Python to read (``last_error``)."""
        if self._busy.is_set():
            self._status("busy: wait for the running action (or press Stop)")
            return
        self._busy.set()
        self.last_error = None

        def run() -> None:
            try:
                fn()
            except Exception as e:  # shown in the page and kept in last_error
                self.last_error = e
                self._status(f"error: {e}")
            finally:
                self._busy.clear()

        threading.Thread(target=run, daemon=True, name="goal-picker-action").start()

    # -- viser events ------------------------------------------------------------------------
    def _on_click(self, event) -> None:
        with self._lock:
            seed = nearest_point_to_ray(self._points, event.ray_origin, event.ray_direction,
                                        radius=self.point_size * 2, mask=self._pickable())  # fmt: skip
            if seed is None:
                return
            if self._labels is not None:
                idx = np.flatnonzero(self._labels == self._labels[seed])
            else:
                idx = None
                if self.segmenter is not None:
                    idx = self.segmenter(self._points, int(seed), self._pickable())
                if idx is None:
                    idx = grow_region(self._points, seed, radius=self.grow_radius, mask=self._pickable())
        self.timings["pick"] = time.perf_counter()
        self.add_group(idx)
        self._status(f"group {len(self._groups) - 1}: {len(idx)} points")

    def _on_rect(self, event) -> None:
        cam = event.client.camera
        T = camera_matrix_from_viser(cam.position, cam.wxyz)
        with self._lock:
            idx = points_in_rect(self._points, T, float(cam.fov), float(cam.aspect),
                                 event.screen_min, event.screen_max, mask=self._pickable())  # fmt: skip
        if idx.size == 0:
            self._status("no points in that rectangle")
            return
        self.timings["pick"] = time.perf_counter()
        self.add_group(idx)
        self._status(f"group {len(self._groups) - 1}: {len(idx)} points")

    # -- drawing -----------------------------------------------------------------------------
    def _remove(self, *slots: str) -> None:
        for s in slots:
            n = self._nodes.pop(s, None)
            if n is not None:
                n.remove()

    def _redraw_groups(self) -> None:
        scene = self.server.scene
        for k in [k for k in self._nodes if k.startswith("group")]:
            self._remove(k)
        for gz in self._gizmos:
            gz.remove()
        self._gizmos = []
        for i, g in enumerate(self._groups):
            col = GROUP_COLORS[i % len(GROUP_COLORS)]
            sel = self._points[g.indices]
            self._nodes[f"group{i}/sel"] = scene.add_point_cloud(
                f"/groups/{i}/selected", sel, np.tile(col, (len(sel), 1)), point_size=self.point_size * 1.3,
                point_shape="rounded")  # fmt: skip
            goal = g.goal_points(self._points).astype(np.float32)
            self._nodes[f"group{i}/goal"] = scene.add_point_cloud(
                f"/groups/{i}/goal", goal, np.tile((col * 0.5 + 127).astype(np.uint8), (len(goal), 1)),
                point_size=self.point_size, point_shape="circle")  # fmt: skip
            c = sel.mean(0)
            gz = scene.add_transform_controls(f"/groups/{i}/gizmo", scale=0.12, line_width=3.0,
                                              position=c + g.translation, wxyz=_R_to_wxyz(g.rotation))  # fmt: skip
            gz.on_update(self._make_gizmo_cb(i))
            self._gizmos.append(gz)
        if "offset" in getattr(self, "_gui", {}):
            t = self._groups[-1].translation if self._groups else np.zeros(3)
            self._updating_gui = True
            self._gui["offset"].value = tuple(float(round(v, 4)) for v in t)
            self._updating_gui = False

    def _make_gizmo_cb(self, i: int):
        def cb(handle) -> None:
            gz = handle.target if hasattr(handle, "target") else handle
            with self._lock:
                if i >= len(self._groups):
                    return
                g = self._groups[i]
                c = self._points[g.indices].mean(0)
                g.translation = np.asarray(gz.position, float) - c
                g.rotation = _wxyz_to_R(gz.wxyz)
                goal = g.goal_points(self._points).astype(np.float32)
                node = self._nodes.get(f"group{i}/goal")
                if node is not None:
                    node.points = goal
            self._changed()

        return cb

    def _draw_rollout(self, result) -> None:
        from pwkit.viz import flow_segments

        self._remove("rollout", "rollout_robot")
        pred, flows = _get(result, "predicted_points"), _get(result, "flows")
        if pred is not None:
            pred = np.asarray(pred, np.float32)
            if pred.ndim != 3 or pred.shape[1:] != self._points.shape:
                raise ShapeError(f"predicted_points: expected shape (T, {len(self._points)}, 3), got {pred.shape}")
            flows = np.concatenate([self._points[None], pred]) if not np.allclose(pred[0], self._points) else pred
        elif flows is not None:
            flows = np.asarray(flows, np.float32)
            if flows.ndim != 3 or flows.shape[0] < 2 or flows.shape[2] != 3:
                raise ShapeError(f"flows: expected shape (1 + T, M, 3) with T >= 1, got {flows.shape}")
        if flows is not None:
            moving = np.linalg.norm(flows[-1] - flows[0], axis=1) > 0.005
            seg, col = flow_segments(flows, upto=len(flows) - 1, stride=1, mask=moving)
            if len(seg):
                self._nodes["rollout"] = self.server.scene.add_line_segments("/rollout/flows", seg, col, thickness=0.002)
        ee = _get(result, "ee_plan")
        self._remove("rollout_gripper")
        if ee is not None and not isinstance(ee, str):
            ee = np.asarray(ee, np.float32)
            path = ee[:, :3, 3] if ee.ndim == 3 else ee[:, :3] if ee.ndim == 2 else None
            if path is not None and len(path) > 1:
                seg = np.stack([path[:-1], path[1:]], 1)
                self._nodes["rollout_gripper"] = self.server.scene.add_line_segments(
                    "/rollout/gripper", seg, GRIPPER_PATH_COLOR, thickness=0.004)  # fmt: skip
        robot = _get(result, "robot_points")
        if robot is not None:
            r = np.asarray(robot, np.float32).reshape(-1, 3)
            self._nodes["rollout_robot"] = self.server.scene.add_point_cloud(
                "/rollout/robot", r, np.tile(np.array(ROLLOUT_COLOR, np.uint8), (len(r), 1)),
                point_size=self.point_size * 0.6)  # fmt: skip

    # -- GUI ---------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        self._updating_gui = False
        self._gui = {
            "help": gui.add_markdown("Click an object (or shift-drag a box) to select it; drag its gizmo "
                                     "or type its goal offset; then Plan. Execute from the notebook "
                                     "(the Execute button under this view, or picker.execute())."),  # fmt: skip
            "offset": gui.add_vector3("goal offset (m)", initial_value=(0.0, 0.0, 0.0), step=0.001),
            "plan": gui.add_button("Plan"),
            "stop": gui.add_button("Stop", color="red"),
            "reset": gui.add_button("Reset"),
            "status": gui.add_markdown("status: ready"),
        }
        self._gui["plan"].on_click(lambda _: self._guarded(self.plan))
        self._gui["reset"].on_click(lambda _: self._guarded(self.reset))
        self._gui["stop"].on_click(lambda _: self.stop())

        def offset_changed(_) -> None:
            if self._updating_gui or not self._groups:
                return
            self.set_goal(len(self._groups) - 1, np.asarray(self._gui["offset"].value, float))

        self._gui["offset"].on_update(offset_changed)

    def _status(self, text: str) -> None:
        node = getattr(self, "_gui", {}).get("status")
        if node is not None:
            node.content = f"status: {text}"
        controls = getattr(self, "_controls", None)
        if controls is not None:
            controls.children[-1].value = f"status: {text}"

    # -- kernel-side controls (the only way to execute) --------------------------------------
    @property
    def controls(self):
        """The kernel-side panel (ipywidgets ``HBox``): **Plan** (:meth:`plan` in a worker
        thread), a progress bar (MPPI iterations), **Execute** (runs :meth:`execute` in a worker
        thread, so Stop stays responsive; errors land in ``last_error`` and the status), **Stop**
        and a status line (last). Its events reach Python through the Jupyter kernel, whose
        connection is authenticated, unlike the viser page's."""
        if self._controls is None:
            import ipywidgets as ipw

            plan = ipw.Button(description="Plan", icon="search", tooltip="Plan toward the goals (worker thread)")
            progress = ipw.IntProgress(value=0, min=0, max=1, description="plan", layout=ipw.Layout(width="180px"))
            execute = ipw.Button(description="Execute", button_style="warning", icon="play",
                                 tooltip="Run the previewed plan on the robot")  # fmt: skip
            stop = ipw.Button(description="Stop", button_style="danger", icon="stop",
                              tooltip="Stop planning (keeps the best plan so far) or the running motion")  # fmt: skip
            status = ipw.Label("status: ready")
            plan.on_click(lambda _: self._guarded(self.plan))
            execute.on_click(lambda _: self._guarded(self.execute))
            stop.on_click(lambda _: self.stop())
            self._progress_widget = progress
            self._controls = ipw.HBox([plan, progress, execute, stop, status])
        return self._controls

    @property
    def plan_button(self):
        """The kernel-side Plan button (``ipywidgets.Button``; ``.click()`` presses it)."""
        return self.controls.children[0]

    @property
    def progress_bar(self):
        """The kernel-side progress bar (``ipywidgets.IntProgress``: iterations done / planned)."""
        return self.controls.children[1]

    @property
    def execute_button(self):
        """The kernel-side Execute button (``ipywidgets.Button``; ``.click()`` presses it)."""
        return self.controls.children[2]

    @property
    def stop_button(self):
        """The kernel-side Stop button."""
        return self.controls.children[3]

    def wait_idle(self, timeout: float = 60.0) -> None:
        """Block until the action started by a button (Plan, Execute, Reset) has finished."""
        t0 = time.monotonic()
        while self._busy.is_set():
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"GoalPicker: the running action did not finish within {timeout} s")
            time.sleep(0.01)

    # -- notebook ----------------------------------------------------------------------------
    def _repr_html_(self) -> str:
        return self.iframe_html()

    def iframe_html(self, height: int = 520) -> str:
        """An ``<iframe>`` of the live view."""
        return (f'<iframe src="{_html.escape(self.url)}" style="width:100%;height:{int(height)}px;border:0" '
                'allow="fullscreen"></iframe>')  # fmt: skip

    def show(self, height: int = 520, *, controls: bool = True) -> None:
        """Display the live view in the notebook (an IFrame to the 127.0.0.1 server) and, under
        it, the kernel-side :attr:`controls` (Execute, Stop)."""
        from IPython.display import display

        html = self.iframe_html(height)
        display({"text/html": html}, raw=True)  # raw HTML: IPython's HTML() warns about iframes
        if controls:
            display(self.controls)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            with _quiet_viser():
                server.stop()
        controls, self._controls = getattr(self, "_controls", None), None
        self._progress_widget = None
        if controls is not None:
            for w in (*controls.children, controls):
                w.close()

    def __enter__(self) -> GoalPicker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # best effort: never leave a server behind
        try:
            self.close()
        except Exception:
            pass



def _check_tool_frame(ik, who: str) -> None:
    from pwkit.robot import DROID_T_LINK8_TCP

    if getattr(ik, "ee_link", "panda_link8") != "panda_link8" or not np.allclose(ik.T_link_ee, DROID_T_LINK8_TCP):
        raise ConfigError(f"{who}: expected a planner whose IK aims pwkit.robot's tool frame "
                          f"(panda_link8 @ DROID_T_LINK8_TCP), got {ik.ee_link!r}")  # fmt: skip


def _plan_dict(res, *, same_points: bool, groups: list[GoalGroup], points: np.ndarray) -> dict:
    from pwkit.robot import FINGER_CLOSED, FINGER_OPEN

    T = res.T_ee[1:].detach().cpu().numpy().astype(np.float64)
    joints = res.joints[1:].detach().cpu().numpy()
    flows = res.flows.detach().cpu().numpy()
    out = {"flows": flows, "flow_points": points, "flow_groups": groups, "ee_plan": T,
           "gripper": np.clip(joints[:, 7], FINGER_OPEN, FINGER_CLOSED), "joint_plan": joints, "result": res}  # fmt: skip
    if same_points:
        out["predicted_points"] = flows[1:]
    return out


def _progress_callback(progress, total: int):
    if progress is None:
        return None
    return lambda it, info: progress(it, total)


def mppi_callback(planner, driver, *, rng: int | None = None) -> Callable[..., dict]:
    """A GoalPicker ``planner`` callback around a ``pwkit.plan.MPPIPlanner`` whose dynamics
    predict from the picker's own points (the toy, the simulator oracle): plans from the
    driver's current joints toward the groups' goal points and returns ``predicted_points``
    (H, N, 3), ``flows`` (1 + H, N, 3), ``ee_plan`` (H, 4, 4) of the tool frame (for display),
    ``gripper`` (H,), ``joint_plan`` (H, 8) (what Execute runs) and the planner's ``result``.
    Reports each MPPI iteration to the picker's progress bar and stops on its Stop buttons."""
    from pwkit.plan import PointGoal

    _check_tool_frame(planner.ik, "mppi_callback")

    def plan(points: np.ndarray, groups: list[GoalGroup], *, progress=None) -> dict:
        goals = [PointGoal(g.indices, g.goal_points(points)) for g in groups]
        q0 = driver.state().joint_vector
        res = planner.plan(points, q0, goals, rng=rng,
                           callback=_progress_callback(progress, planner.config.num_iterations))  # fmt: skip
        return _plan_dict(res, same_points=True, groups=groups, points=np.asarray(points))

    plan.supports_progress = True
    return plan


def world_model_callback(model, cameras, driver, config=None, *, ik=None, max_batch: int | None = None,
                         radius: float = 0.015, rng: int | None = None) -> Callable[..., dict]:  # fmt: skip
    """A GoalPicker ``planner`` callback that plans through a PointWorld world model.

    On each plan the model's scene is built from ``cameras`` (as ``pwkit.tasks.run_episode``
    does) keeping the neighbourhood of the clicked points under the model's point budget
    (``keep_near``); each group moves to the model's points near it
    (:func:`pwkit.control.transfer_group`, same rigid goal); MPPI plans from the driver's
    current joints. Returns ``flows`` (1 + H, M, 3) over the model's M points, ``flow_points``
    (M, 3), ``flow_groups`` (the groups over them), ``ee_plan``, ``gripper``, ``joint_plan`` and
    ``result``, as :func:`mppi_callback`; reports progress and stops on Stop the same way.

    Args:
        model: a ``pwkit.model.WorldModel`` (``pwkit.load_model(path, device=...)``).
        cameras: the camera dicts (``rgb``, ``depth``, ``intrinsic``, ``extrinsic``) of the scene.
        driver: a connected ``pwkit.control.FrankaDriver`` (its joints start the plan).
        config: ``pwkit.plan.MPPIConfig``.
        ik: a ``pwkit.robot.IKSolver`` (default: the DROID tool frame).
        max_batch: candidates per model call (see ``WorldModelDynamics``).
        radius: how near (m) a model point must be to a clicked point to join its group.
        rng: seed of the MPPI noise (default: the config's).
    """
    from pwkit.control import transfer_group
    from pwkit.plan import MPPIPlanner, PointGoal, WorldModelDynamics
    from pwkit.robot import IKSolver

    ik = ik or IKSolver()
    _check_tool_frame(ik, "world_model_callback")
    cams = [{k: c[k] for k in ("rgb", "depth", "intrinsic", "extrinsic")} for c in cameras]

    def plan(points: np.ndarray, groups: list[GoalGroup], *, progress=None) -> dict:
        points = np.asarray(points)
        clicked = points[np.unique(np.concatenate([g.indices for g in groups]))]
        dyn = WorldModelDynamics(model, cams, keep_near=clicked, max_batch=max_batch)
        mpts = dyn.points.detach().cpu().numpy()
        mgroups = [transfer_group(g, points, mpts, radius=radius) for g in groups]
        planner = MPPIPlanner(dyn, config, ik=ik)
        goals = [PointGoal(g.indices, g.goal_points(mpts)) for g in mgroups]
        res = planner.plan(mpts, driver.state().joint_vector, goals, rng=rng,
                           callback=_progress_callback(progress, planner.config.num_iterations))  # fmt: skip
        return _plan_dict(res, same_points=False, groups=mgroups, points=mpts)

    plan.supports_progress = True
    return plan


__all__ = ["GoalPicker", "mppi_callback", "world_model_callback"]
