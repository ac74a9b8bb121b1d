"""GoalPicker: pick object points and their goals in a live 3D view, plan, execute.

A viser server on 127.0.0.1 (background threads, nothing blocks) shows the scene points; the
notebook embeds it as an IFrame. The view selects goals and previews plans; it cannot move the
arm. viser's websocket accepts any client from any origin, without authentication, so nothing
that moves the robot is reachable through it: the command that executes comes through the
Jupyter kernel only, as the **Execute** button of :attr:`GoalPicker.controls` (ipywidgets,
displayed under the view by ``show()``) or the Python call ``picker.execute()``. In the view:

- **click** an object: the scene point nearest the click ray is found (points themselves take no
  clicks in viser), and the object it belongs to (its ``labels`` segment, or the points connected
  to it within ``grow_radius``) becomes a new goal group;
- **shift + drag** a rectangle: the points inside it become a new group;
- **drag the gizmo** of a group (or type its "goal offset" in the panel) to place the group's goal;
- buttons **Plan** (calls your ``planner``; the predicted rollout is drawn), **Stop** (the
  driver's ``stop()``: it only ever holds the arm still) and **Reset**.

In the notebook, under the view: **Execute** (runs the previewed plan on your ``driver`` or
``executor``) and **Stop**. Execute refuses a plan whose goals changed after it was made (press
Plan again). Callbacks registered with ``on_change`` / ``on_plan`` run for events from any viser
client: never execute from them.

Everything is readable and settable from Python (``value``, ``add_group``, ``set_goal``,
``plan()``, ``execute()``), so SMOKE runs and tests drive it without a mouse. The picking math
lives in :mod:`pwkit.control` (``nearest_point_to_ray``, ``points_in_rect``, ``grow_region``).

Conventions: points (N, 3) m in the world (= robot base) frame; goals are rigid motions of a
group about its centroid (:class:`pwkit.control.GoalGroup`); viser's wxyz quaternions are
converted here only.
"""

from __future__ import annotations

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


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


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
            object or dict) may carry ``predicted_points`` (T, N, 3), ``robot_points`` (T, R, 3),
            ``ee_plan`` (T, 7) with ``gripper`` (T,), or ``joint_plan`` (T, 7|8).
        driver: a connected ``pwkit.control.FrankaDriver``; Execute (kernel side only) runs the
            result's ``ee_plan`` (or ``joint_plan``) on it.
        executor: instead of ``driver``, ``executor(result) -> report``.
        ignore_below_z: points below this height (m) are never picked (e.g. the table top).
        grow_radius: neighbour distance (m) for region growing.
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
            self._remove("rollout", "rollout_robot")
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
    def plan(self):
        """Call the planner on the current groups, draw its predicted rollout, return the result."""
        if self.planner is None:
            raise ConfigError("GoalPicker.plan(): no planner; pass planner=fn(points, groups)")
        groups = self.value
        if not groups:
            raise ConfigError("GoalPicker.plan(): nothing selected; click an object or call add_group()")
        self.timings["plan_start"] = time.perf_counter()
        self._status("planning ...")
        result = self.planner(self.points, groups)
        self.timings["plan_end"] = time.perf_counter()
        with self._lock:
            self.last_plan = result
            self._plan_groups = groups
            self._draw_rollout(result)
        self._status(f"planned in {self.timings['plan_end'] - self.timings['plan_start']:.2f} s")
        for fn in list(self._plan_callbacks):
            fn(result)
        return result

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
        """Stop a running execution (the driver's ``stop()``; works while Execute runs)."""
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
        pred = _get(result, "predicted_points")
        if pred is not None:
            pred = np.asarray(pred, np.float32)
            if pred.ndim != 3 or pred.shape[1:] != self._points.shape:
                raise ShapeError(f"predicted_points: expected shape (T, {len(self._points)}, 3), got {pred.shape}")
            flows = np.concatenate([self._points[None], pred]) if not np.allclose(pred[0], self._points) else pred
            moving = np.linalg.norm(flows[-1] - flows[0], axis=1) > 0.005
            seg, col = flow_segments(flows, upto=len(flows) - 1, stride=1, mask=moving)
            if len(seg):
                self._nodes["rollout"] = self.server.scene.add_line_segments("/rollout/flows", seg, col, thickness=0.002)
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
            "offset": gui.add_vector3("goal offset (m)", initial_value=(0.0, 0.0, 0.0), step=0.01),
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
        """The kernel-side panel (ipywidgets ``HBox``): **Execute** (runs :meth:`execute` in a
        worker thread, so Stop stays responsive; errors land in ``last_error`` and the status),
        **Stop** and a status line. Its events reach Python through the Jupyter kernel, whose
        connection is authenticated, unlike the viser page's."""
        if self._controls is None:
            import ipywidgets as ipw

            execute = ipw.Button(description="Execute", button_style="warning", icon="play",
                                 tooltip="Run the previewed plan on the robot")  # fmt: skip
            stop = ipw.Button(description="Stop", button_style="danger", icon="stop")
            status = ipw.Label("status: ready")
            execute.on_click(lambda _: self._guarded(self.execute))
            stop.on_click(lambda _: self.stop())
            self._controls = ipw.HBox([execute, stop, status])
        return self._controls

    @property
    def execute_button(self):
        """The kernel-side Execute button (``ipywidgets.Button``; ``.click()`` presses it)."""
        return self.controls.children[0]

    @property
    def stop_button(self):
        """The kernel-side Stop button."""
        return self.controls.children[1]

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

    def show(self, height: int = 520, *, controls: bool = True):
        """Display the live view in the notebook (an IFrame to the 127.0.0.1 server) and, under
        it, the kernel-side :attr:`controls` (Execute, Stop)."""
        from IPython.display import HTML, display

        obj = HTML(self.iframe_html(height))
        display(obj)
        if controls:
            display(self.controls)
        return obj

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            server.stop()
        controls, self._controls = getattr(self, "_controls", None), None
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



def mppi_callback(planner, driver) -> Callable[[np.ndarray, list[GoalGroup]], dict]:
    """A GoalPicker ``planner`` callback around a ``pwkit.plan.MPPIPlanner``: plans from the
    driver's current joints toward the groups' goal points and returns ``predicted_points``
    (H, N, 3), ``ee_plan`` (H, 4, 4) of the tool frame (for display), ``gripper`` (H,),
    ``joint_plan`` (H, 8) (what Execute runs) and the planner's ``result``."""
    from pwkit.plan import PointGoal
    from pwkit.robot import DROID_T_LINK8_TCP, FINGER_CLOSED, FINGER_OPEN

    if getattr(planner.ik, "ee_link", "panda_link8") != "panda_link8" or not np.allclose(
        planner.ik.T_link_ee, DROID_T_LINK8_TCP
    ):
        raise ConfigError("mppi_callback: expected a planner whose IK aims pwkit.robot's tool frame "
                          f"(panda_link8 @ DROID_T_LINK8_TCP), got {planner.ik.ee_link!r}")  # fmt: skip

    def plan(points: np.ndarray, groups: list[GoalGroup]) -> dict:
        goals = [PointGoal(g.indices, g.goal_points(points)) for g in groups]
        q0 = driver.state().joint_vector
        res = planner.plan(points, q0, goals)
        T = res.T_ee[1:].detach().cpu().numpy().astype(np.float64)
        joints = res.joints[1:].detach().cpu().numpy()
        return {"predicted_points": res.flows[1:].detach().cpu().numpy(), "ee_plan": T,
                "gripper": np.clip(joints[:, 7], FINGER_OPEN, FINGER_CLOSED), "joint_plan": joints, "result": res}  # fmt: skip

    return plan


__all__ = ["GoalPicker", "mppi_callback"]
