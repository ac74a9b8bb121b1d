"""Viser scenes of clips and predictions: live server (127.0.0.1) and static notebook embeds.

Conventions: pwkit poses are xyzw; viser wants wxyz (converted here only). Scene points are drawn
in their colours at the current frame, flows as turbo time-coloured segments up to that frame,
robot points in magenta, cameras as frustums with their RGB images. Nothing blocks: the live
server runs in viser's background thread, and the static embed is self-contained HTML.
"""

from __future__ import annotations

import socket
from typing import Literal

import numpy as np

from ._content import MAGENTA, SceneContent, error_colors, flow_segments, turbo

Mode = Literal["gt", "pred", "error"]


def _wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    from pwkit.geometry import matrix_to_quat

    q = matrix_to_quat(np.asarray(R, np.float64))  # xyzw, qw >= 0
    return np.array([q[3], q[0], q[1], q[2]])


def free_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on ``host``."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class ClipScene:
    """A clip drawn into a viser server, with a frame slider, playback and display controls.

    Args:
        server: a ``viser.ViserServer``.
        content: what to draw (`pwkit.viz.content_from_sample` / `content_from_prepared`).
        point_size: scene point size, m.
        flow_stride: draw the flow of every n-th point (density).
        moving_only: draw flows of moving points only (> 1 cm).
        gui: add the GUI controls (off for static embeds).
        prefix: scene-node name prefix (several clips in one server).
    """

    def __init__(
        self,
        server,
        content: SceneContent,
        *,
        point_size: float = 0.004,
        flow_stride: int = 4,
        moving_only: bool = True,
        gui: bool = True,
        prefix: str = "/clip",
    ):
        self.server, self.content, self.prefix = server, content, prefix
        self.point_size, self.flow_stride, self.moving_only = point_size, flow_stride, moving_only
        self.mode: Mode = "gt"
        self.frame = 0
        self._nodes: dict[str, object] = {}
        self._gui: dict[str, object] = {}
        for cam in content.cameras:
            T = cam.T_world_cam
            H, W = (cam.rgb.shape[:2] if cam.rgb is not None else (180, 320))
            fov = 2 * np.arctan2(H / 2, cam.K[1, 1])
            self._nodes[f"cam/{cam.name}"] = server.scene.add_camera_frustum(
                f"{prefix}/cameras/{cam.name}", fov=float(fov), aspect=W / H, scale=0.08,
                image=cam.rgb, format="jpeg", wxyz=_wxyz_from_matrix(T[:3, :3]), position=T[:3, 3],
                thickness=0.002,
            )  # fmt: skip
        self._draw()
        if gui:
            self._add_gui()

    # -- drawing ------------------------------------------------------------------------------
    def _flows(self) -> np.ndarray:
        c = self.content
        return c.pred_flows if self.mode in ("pred", "error") and c.pred_flows is not None else c.flows

    def _draw(self) -> None:
        c, t = self.content, self.frame
        flows = self._flows()
        colors = c.colors
        if self.mode == "error" and c.pred_flows is not None:
            colors = error_colors(np.linalg.norm(c.pred_flows[t] - c.flows[t], axis=-1))
        self._put("points", self.server.scene.add_point_cloud, f"{self.prefix}/scene", flows[t], colors,
                  point_size=self.point_size, point_shape="rounded")  # fmt: skip
        mask = c.moving() if self.moving_only else None
        seg, col = flow_segments(flows, upto=t, stride=self.flow_stride, mask=mask)
        if seg.shape[0]:
            self._put("flows", self.server.scene.add_line_segments, f"{self.prefix}/flows", seg, col, thickness=0.0015)
        elif "flows" in self._nodes:
            self._nodes.pop("flows").remove()
        if c.robot is not None:
            self._put("robot", self.server.scene.add_point_cloud, f"{self.prefix}/robot", c.robot[min(t, c.robot.shape[0] - 1)],
                      MAGENTA, point_size=self.point_size * 1.2, point_shape="rounded")  # fmt: skip

    def _put(self, slot: str, fn, name: str, *args, **kw) -> None:
        old = self._nodes.get(slot)
        if old is not None and slot in ("points", "robot") and hasattr(old, "points"):
            old.points = np.asarray(args[0], np.float32)
            if slot == "points":
                old.colors = np.asarray(args[1])
            old.point_size = kw.get("point_size", old.point_size)
            return
        if old is not None:
            old.remove()
        self._nodes[slot] = fn(name, *args, **kw)

    def set_frame(self, t: int) -> None:
        """Show step ``t`` (0..T-1)."""
        self.frame = int(np.clip(t, 0, self.content.num_steps - 1))
        self._draw()

    def set_mode(self, mode: Mode) -> None:
        """``"gt"`` (ground truth), ``"pred"`` (prediction) or ``"error"`` (prediction coloured
        by its distance to the ground truth)."""
        if mode not in ("gt", "pred", "error"):
            raise ValueError(f"mode {mode!r} unknown; choose from ['gt', 'pred', 'error']")
        self.mode = mode
        self._draw()

    def set_display(self, *, point_size: float | None = None, flow_stride: int | None = None, moving_only: bool | None = None) -> None:
        """Change point size / flow density / moving-only flows and redraw."""
        if point_size is not None:
            self.point_size = float(point_size)
        if flow_stride is not None:
            self.flow_stride = max(int(flow_stride), 1)
        if moving_only is not None:
            self.moving_only = bool(moving_only)
        self._draw()

    def _add_gui(self) -> None:
        gui = self.server.gui
        T = self.content.num_steps
        s = gui.add_slider("frame", min=0, max=T - 1, step=1, initial_value=0)
        play = gui.add_checkbox("play", False)
        modes = ["gt", "pred", "error"] if self.content.pred_flows is not None else ["gt"]
        mode = gui.add_dropdown("show", modes, initial_value="gt")
        size = gui.add_slider("point size", min=0.001, max=0.02, step=0.001, initial_value=self.point_size)
        dens = gui.add_slider("flow every n-th point", min=1, max=32, step=1, initial_value=self.flow_stride)
        mov = gui.add_checkbox("flows of moving points only", self.moving_only)
        s.on_update(lambda _: self.set_frame(s.value))
        mode.on_update(lambda _: self.set_mode(mode.value))
        size.on_update(lambda _: self.set_display(point_size=size.value))
        dens.on_update(lambda _: self.set_display(flow_stride=dens.value))
        mov.on_update(lambda _: self.set_display(moving_only=mov.value))
        self._gui = {"frame": s, "play": play, "mode": mode, "size": size, "density": dens, "moving": mov}

        def _tick():
            import time

            while self._gui:
                if play.value:
                    s.value = (s.value + 1) % T
                time.sleep(0.15)

        import threading

        threading.Thread(target=_tick, daemon=True).start()

    def remove(self) -> None:
        """Remove every node and control of this clip."""
        for n in self._nodes.values():
            n.remove()
        self._nodes.clear()
        gui, self._gui = self._gui, {}
        for g in gui.values():
            g.remove()


def serve_clip(content: SceneContent, *, host: str = "127.0.0.1", port: int | None = None, **kw):
    """Start a live viser server (background thread; bound to 127.0.0.1 by default) showing
    ``content``. Returns ``(server, ClipScene)``; ``server.stop()`` ends it. Open
    ``http://{host}:{port}`` or embed it as an IFrame."""
    import viser

    server = viser.ViserServer(host=host, port=port or free_port(host), verbose=False)
    return server, ClipScene(server, content, **kw)


def clip_html(content: SceneContent, *, timeline: bool = True, step_seconds: float = 0.3, dark_mode: bool = False, **kw) -> str:
    """A self-contained HTML page (works offline) of the clip; with ``timeline`` the frames play
    on the embedded viewer's timeline."""
    import viser

    host = "127.0.0.1"
    server = viser.ViserServer(host=host, port=free_port(host), verbose=False)
    try:
        scene = ClipScene(server, content, gui=False, **kw)
        ser = server.get_scene_serializer()
        if timeline:
            for t in range(1, content.num_steps):
                ser.insert_sleep(step_seconds)
                scene.set_frame(t)
                # a message queued after the serializer was created is recorded by it
        html = ser.as_html(dark_mode)
    finally:
        server.stop()
    return html


def _embed(page: str, height: int):
    """Display an offline HTML page as an IFrame in a notebook; the page itself outside IPython."""
    import html as _html

    try:
        from IPython.display import HTML, display
    except ImportError:  # pragma: no cover
        return page
    obj = HTML(f'<iframe srcdoc="{_html.escape(page)}" style="width:100%;height:{int(height)}px;border:0"></iframe>')
    display(obj)
    return obj


def show_clip(content: SceneContent, *, height: int = 500, **kw):
    """Display a static, offline embed of the clip in a notebook (an IFrame of `clip_html`).
    Returns the IPython display object (or the HTML string outside IPython)."""
    return _embed(clip_html(content, **kw), height)


def robot_flows_html(points: np.ndarray, *, context: np.ndarray | None = None, max_lines: int = 150,
                     step_seconds: float = 0.1, camera_position=(1.1, -0.9, 0.8), look_at=(0.4, 0.0, 0.35),
                     port: int | None = None, dark_mode: bool = False) -> str:
    """A self-contained HTML page (works offline) of robot point flows played on a timeline.

    Draws the base frame, a flow line per step for about ``max_lines`` of the points (coloured by
    time, turbo), the points at the current step in magenta and, optionally, context points
    (e.g. the whole arm) in grey.

    Args:
        points: (T, N, 3) float32, m, robot base frame: one trajectory's robot points.
        context: optional (T, M, 3) points moving with them, drawn grey.
        max_lines: at most about this many flow lines (every k-th point).
        step_seconds: timeline time per step.
        camera_position / look_at: the initial view, m.
        port: the temporary viser server's port on 127.0.0.1 (default: a free one).
        dark_mode: the viewer's theme.
    """
    import viser

    P = np.asarray(points, np.float32)
    if P.ndim != 3 or P.shape[-1] != 3:
        from pwkit.errors import ShapeError

        raise ShapeError(f"points: expected (T, N, 3), got {P.shape}")
    T, N = P.shape[:2]
    host = "127.0.0.1"
    server = viser.ViserServer(host=host, port=port or free_port(host), verbose=False)
    try:
        server.initial_camera.position = tuple(camera_position)
        server.initial_camera.look_at = tuple(look_at)
        server.scene.add_frame("/base", axes_length=0.15, axes_radius=0.004)
        every = max(1, N // max(1, int(max_lines)))
        seg = np.stack([P[:-1, ::every], P[1:, ::every]], axis=2).reshape(-1, 2, 3)
        tcol = np.repeat(turbo(np.linspace(0, 1, max(T - 1, 1)))[: T - 1, None], P[:, ::every].shape[1], 1).reshape(-1, 3)
        if len(seg):
            server.scene.add_line_segments("/flows", seg, np.repeat(tcol[:, None], 2, 1), thickness=0.002)
        ctx = None
        if context is not None:
            C = np.asarray(context, np.float32)
            ctx = server.scene.add_point_cloud("/context", C[0], colors=(150, 150, 150), point_size=0.004)
        cloud = server.scene.add_point_cloud("/points", P[0], colors=MAGENTA, point_size=0.004)
        ser = server.get_scene_serializer()
        for t in range(T):
            cloud.points = P[t]
            if ctx is not None:
                ctx.points = C[t]
            ser.insert_sleep(step_seconds)
        html = ser.as_html(dark_mode)
    finally:
        server.stop()
    return html


def show_robot_flows(points: np.ndarray, *, height: int = 450, **kw):
    """Display :func:`robot_flows_html` as a static, offline embed in a notebook (an IFrame);
    the same arguments. Returns the IPython display object (or the HTML string outside IPython)."""
    return _embed(robot_flows_html(points, **kw), height)
