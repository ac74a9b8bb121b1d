"""Viser scenes of clips and predictions: live server (127.0.0.1) and static notebook embeds.

Conventions: pwkit poses are xyzw; viser wants wxyz (converted here only). Scene points are drawn
in their colours at the current frame, flows as turbo time-coloured segments up to that frame,
robot points in magenta, cameras as frustums with their RGB images. A prediction adds two layers
(nodes ``<prefix>/gt|pred|error/...``): switched in the live panel, side by side in static pages.
Views open framed on where things move (`focus_points`, `frame_camera`). Nothing blocks: the live
server runs in viser's background thread, and the static embed is self-contained HTML. Nothing
is printed: viser's banner and "Server stopped" are swallowed (`quiet_viser_server`).
"""

from __future__ import annotations

import contextlib
import io
import socket
from typing import Literal

import numpy as np

from ._content import MAGENTA, SceneContent, error_colors, flow_segments, turbo


def _wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    from pwkit.geometry import matrix_to_quat

    q = matrix_to_quat(np.asarray(R, np.float64))  # xyzw, qw >= 0
    return np.array([q[3], q[0], q[1], q[2]])


def free_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on ``host``."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


Layer = Literal["gt", "pred", "error"]
Layout = Literal["overlay", "side_by_side"]
LAYERS: tuple[Layer, ...] = ("gt", "pred", "error")
LAYER_TITLES = {"gt": "ground truth", "pred": "prediction", "error": "error"}


@contextlib.contextmanager
def _quiet():
    """Swallow what viser prints (its URL banner, "Server stopped"): a notebook cell should show
    the view, not a dead address of a temporary server."""
    import rich
    from rich.console import Console

    # viser prints through rich's global console, which in Jupyter renders as a display output
    # (not through sys.stdout): swap that console for a silent one as well
    saved = rich._console
    rich._console = Console(file=io.StringIO(), force_jupyter=False)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        rich._console = saved


def quiet_viser_server(host: str = "127.0.0.1", port: int | None = None):
    """A ``viser.ViserServer`` on ``host`` (default 127.0.0.1, a free port) that prints no banner.
    Stop it with `stop_quietly`."""
    import viser

    with _quiet():
        return viser.ViserServer(host=host, port=port or free_port(host), verbose=False)


def stop_quietly(server) -> None:
    """``server.stop()`` without viser's "Server stopped" line (stop joins its thread)."""
    with _quiet():
        server.stop()


def _view_bounds(points: np.ndarray, q: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """The box of (M, 3) points between their ``q``-th and ``100 - q``-th percentiles."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    P = P[np.isfinite(P).all(1)]
    if len(P) == 0:
        return np.zeros(3), np.ones(3)
    return np.percentile(P, q, axis=0), np.percentile(P, 100 - q, axis=0)


def frame_camera(
    server,
    points: np.ndarray,
    *,
    direction=(1.0, 0.0, 0.75),
    aspect: float = 2.0,
    margin: float = 1.15,
) -> tuple[np.ndarray, np.ndarray]:
    """Point the server's initial camera at ``points`` so that they fill the view.

    Args:
        server: a ``viser.ViserServer``.
        points: (M, 3) float, m: what should be in view (e.g. `focus_points`).
        direction: from the scene's centre toward the camera (normalised here); the default
            looks at the robot from the far side of the table, from above.
        aspect: the expected width / height of the view.
        margin: extra room around the box.

    Returns:
        ``(position, look_at)`` of the camera, m.
    """
    lo, hi = _view_bounds(points, q=0.0)
    centre, size = (lo + hi) / 2, np.maximum(hi - lo, 0.05)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    fov = 75.0 * np.pi / 180  # viser's default vertical field of view
    tan_v = np.tan(fov / 2)
    tan_h = tan_v * aspect
    # the box's corners in the camera's axes (forward -d, right, up)
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right = right / max(np.linalg.norm(right), 1e-9)
    up = np.cross(right, -d)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * size / 2
    half_w, half_h = np.abs(corners @ right).max(), np.abs(corners @ up).max()
    front = (corners @ d).max()
    dist = margin * max(half_w / tan_h, half_h / tan_v) + 0.5 * front
    position = centre + d * dist
    server.scene.set_up_direction("+z")
    server.initial_camera.position = tuple(position)
    server.initial_camera.look_at = tuple(centre)
    server.initial_camera.up = (0.0, 0.0, 1.0)
    return position, centre


def focus_points(content: SceneContent, *, min_size=(0.5, 0.5, 0.25)) -> np.ndarray:
    """(M, 3) points a view of ``content`` should be framed on: where things happen.

    The moving points (> 1 cm) over the whole clip and the robot points when anything moves;
    otherwise the middle 80 % of the scene points (a floor or a far wall seen by a camera would
    make the whole cloud metres wide). Two corners are added so that the box spans at least
    ``min_size`` m around its centre.
    """
    c = content
    mv = c.moving()
    parts = [c.flows[:, mv].reshape(-1, 3)] if mv.any() else []
    if parts and c.robot is not None:
        parts.append(c.robot.reshape(-1, 3))
    if not parts:
        P = c.flows[0]
        lo, hi = np.percentile(P, 10, axis=0), np.percentile(P, 90, axis=0)
        parts = [P[((P >= lo) & (P <= hi)).all(1)]]
    P = np.concatenate(parts, 0).astype(np.float64)
    P = P[np.isfinite(P).all(1)]
    if len(P) == 0:
        P = np.zeros((1, 3))
    lo, hi = P.min(0), P.max(0)
    mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, np.asarray(min_size) / 2)
    return np.concatenate([P, [mid - half, mid + half]], 0).astype(np.float32)


class ClipScene:
    """A clip drawn into a viser server as switchable layers, with a frame slider, playback and
    display controls.

    Layers: ``"gt"`` (ground-truth points in their colours and their flows), ``"pred"`` (the
    predicted points and flows), ``"error"`` (the predicted points coloured by their distance to
    the ground truth, turbo, 0 to the 99th percentile over the clip). The last two exist only when
    the content has a prediction. With ``layout="overlay"`` the layers are drawn in place and
    switched on and off (GUI checkboxes, `set_layers`); with ``"side_by_side"`` every layer is
    shown, each shifted along +y by the width of where things move, labelled, with the points near
    the motion only and without the camera frustums (what static embeds use, since they have no
    controls).

    Args:
        server: a ``viser.ViserServer``.
        content: what to draw (`pwkit.viz.content_from_sample` / `content_from_prepared`).
        layout: ``"overlay"`` or ``"side_by_side"``.
        layers: the layers shown at the start (default: ``"gt"`` and, with a prediction,
            ``"pred"`` in overlay; all in side by side).
        point_size: scene point size, m.
        flow_stride: draw the flow of every n-th point (density).
        moving_only: draw flows of moving points only (> 1 cm).
        gui: add the GUI controls (off for static embeds).
        prefix: scene-node name prefix (several clips in one server).
        frame_view: point the server's initial camera at the scene (`frame_camera`).
    """

    def __init__(
        self,
        server,
        content: SceneContent,
        *,
        layout: Layout = "overlay",
        layers: tuple[Layer, ...] | list[Layer] | None = None,
        point_size: float = 0.004,
        flow_stride: int = 4,
        moving_only: bool = True,
        gui: bool = True,
        prefix: str = "/clip",
        frame_view: bool = True,
    ):
        if layout not in ("overlay", "side_by_side"):
            raise ValueError(f"layout {layout!r} unknown; choose from ['overlay', 'side_by_side']")
        self.server, self.content, self.prefix, self.layout = server, content, prefix, layout
        self.point_size, self.flow_stride, self.moving_only = point_size, flow_stride, moving_only
        self.available: tuple[Layer, ...] = LAYERS if content.pred_flows is not None else ("gt",)
        if layers is None:
            layers = self.available if layout == "side_by_side" else self.available[:2]
        self.layers: dict[Layer, bool] = {k: False for k in self.available}
        self._set_layers_quiet(layers)
        self.frame = 0
        self._nodes: dict[str, object] = {}
        self._gui: dict[str, object] = {}
        lo, hi = _view_bounds(focus_points(content), q=0.0)
        self._shift = np.array([0.0, 1.3 * float(hi[1] - lo[1]), 0.0], np.float32)
        # side by side, each panel holds the points near the motion (the focus box, 10 % wider)
        # so that a wide table or floor does not run into the next panel; the labels say so
        self.shown = np.ones(content.flows.shape[1], bool)
        if layout == "side_by_side" and len(self.available) > 1:
            pad = 0.05 * (hi - lo)
            self.shown = ((content.flows[0] >= lo - pad) & (content.flows[0] <= hi + pad)).all(1)
        if content.pred_flows is not None:
            err = np.linalg.norm(content.pred_flows - content.flows, axis=-1)[:, self.shown]
            self.error_vmax = float(np.percentile(err, 99)) if err.size else 1.0
        else:
            self.error_vmax = None
        side_by_side = layout == "side_by_side" and len(self.available) > 1
        for cam in [] if side_by_side else content.cameras:  # side by side: panels only
            T = cam.T_world_cam
            H, W = cam.rgb.shape[:2] if cam.rgb is not None else (180, 320)
            fov = 2 * np.arctan2(H / 2, cam.K[1, 1])
            self._nodes[f"cam/{cam.name}"] = server.scene.add_camera_frustum(
                f"{prefix}/cameras/{cam.name}", fov=float(fov), aspect=W / H, scale=0.08,
                image=cam.rgb, format="jpeg", wxyz=_wxyz_from_matrix(T[:3, :3]), position=T[:3, 3],
                thickness=0.002,
            )  # fmt: skip
        if layout == "side_by_side" and len(self.available) > 1:
            top = float(hi[2]) + 0.05
            for k in self.available:
                title = LAYER_TITLES[k]
                if k == "gt" and not self.shown.all():
                    title += f" (the {int(self.shown.sum())} of {self.shown.size} points near the motion)"
                if k == "error":
                    title += f" (blue 0, red {100 * self.error_vmax:.1f} cm)"
                pos = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, top]) + self._offset(k)
                self._nodes[f"label/{k}"] = server.scene.add_label(
                    f"{prefix}/{k}/label",
                    title,
                    position=pos,
                    anchor="bottom-center",
                    font_screen_scale=0.8,
                )
        if frame_view:
            frame_camera(server, self._view_points())
        self._draw()
        if gui:
            self._add_gui()

    # -- drawing ------------------------------------------------------------------------------
    def _offset(self, layer: Layer) -> np.ndarray:
        if self.layout != "side_by_side":
            return np.zeros(3, np.float32)
        return self._shift * self.available.index(layer)

    def _view_points(self) -> np.ndarray:
        base = focus_points(self.content)
        shown = [k for k in self.available if self.layers[k]] or ["gt"]
        return np.concatenate([base + self._offset(k) for k in shown], 0)

    def _set_layers_quiet(self, layers) -> None:
        layers = list(layers)
        bad = [k for k in layers if k not in LAYERS]
        if bad:
            raise ValueError(f"layer {bad[0]!r} unknown; choose from {list(LAYERS)}")
        missing = [k for k in layers if k not in self.available]
        if missing:
            raise ValueError(
                f"layer {missing[0]!r} needs a prediction; this content has {list(self.available)}"
            )
        for k in self.available:
            self.layers[k] = k in layers

    @property
    def mode(self) -> Layer:
        """The first layer shown (``"gt"`` when none is)."""
        return next((k for k in LAYERS if self.layers.get(k)), "gt")

    def layer_points(self, layer: Layer, t: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(points (M, 3) float32, colors (M, 3) uint8)`` of ``layer`` at step ``t`` (default:
        the current frame), as drawn: the ``shown`` points (all of them in overlay; side by side
        those near the motion), side-by-side offset included."""
        c, t = self.content, self.frame if t is None else int(t)
        if layer != "gt" and c.pred_flows is None:
            raise ValueError(
                f"layer {layer!r} needs a prediction; this content has {list(self.available)}"
            )
        flows = c.flows if layer == "gt" else c.pred_flows
        colors = c.colors
        if layer == "error":
            colors = error_colors(
                np.linalg.norm(c.pred_flows[t] - c.flows[t], axis=-1), vmax=self.error_vmax
            )
        keep = self.shown
        pts = (flows[t][keep] + self._offset(layer)).astype(np.float32)
        return pts, np.asarray(np.broadcast_to(colors, flows[t].shape)[keep], np.uint8)

    def _draw(self) -> None:
        c, t = self.content, self.frame
        mask = (c.moving() if self.moving_only else np.ones(self.shown.size, bool)) & self.shown
        for k in self.available:
            on = self.layers[k]
            pts, col = self.layer_points(k, t)
            self._put(f"{k}/points", self.server.scene.add_point_cloud, f"{self.prefix}/{k}/scene", pts, col,
                      point_size=self.point_size, point_shape="rounded", visible=on)  # fmt: skip
            if k != "error":
                flows = c.flows if k == "gt" else c.pred_flows
                seg, scol = flow_segments(flows, upto=t, stride=self.flow_stride, mask=mask)
                if seg.shape[0] and on:
                    self._put(f"{k}/flows", self.server.scene.add_line_segments, f"{self.prefix}/{k}/flows",
                              seg + self._offset(k), scol, thickness=0.0015)  # fmt: skip
                elif f"{k}/flows" in self._nodes:
                    self._nodes.pop(f"{k}/flows").remove()
            if c.robot is not None and (k == "gt" or self.layout == "side_by_side"):
                r = c.robot[min(t, c.robot.shape[0] - 1)] + self._offset(k)
                self._put(f"{k}/robot", self.server.scene.add_point_cloud, f"{self.prefix}/{k}/robot", r, MAGENTA,
                          point_size=self.point_size * 1.2, point_shape="rounded",
                          visible=on or self.layout == "overlay")  # fmt: skip

    def _put(self, slot: str, fn, name: str, *args, visible: bool = True, **kw) -> None:
        old = self._nodes.get(slot)
        if old is not None and hasattr(old, "point_size"):  # a point cloud: update in place
            old.points = np.asarray(args[0], np.float32)
            if not slot.endswith("robot"):
                old.colors = np.asarray(args[1])
            old.point_size = kw.get("point_size", old.point_size)
            old.visible = visible
            return
        if old is not None:
            old.remove()
        self._nodes[slot] = fn(name, *args, visible=visible, **kw)

    def set_frame(self, t: int) -> None:
        """Show step ``t`` (0..T-1)."""
        self.frame = int(np.clip(t, 0, self.content.num_steps - 1))
        self._draw()

    def set_layers(self, layers) -> None:
        """Show exactly ``layers`` (a subset of ``["gt", "pred", "error"]``) and redraw."""
        self._set_layers_quiet(layers)
        for k, box in self._gui.get("layers", {}).items():
            if bool(box.value) != self.layers[k]:
                box.value = self.layers[k]
        self._draw()

    def set_mode(self, mode: Layer) -> None:
        """Show one layer only: ``"gt"`` (ground truth), ``"pred"`` (prediction) or ``"error"``
        (prediction coloured by its distance to the ground truth)."""
        if mode not in LAYERS:
            raise ValueError(f"mode {mode!r} unknown; choose from {list(LAYERS)}")
        self.set_layers([mode])

    def set_display(
        self,
        *,
        point_size: float | None = None,
        flow_stride: int | None = None,
        moving_only: bool | None = None,
    ) -> None:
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
        boxes = {}
        for k in self.available:
            boxes[k] = gui.add_checkbox(f"show {LAYER_TITLES[k]}", self.layers[k])

        def _toggle(_):
            self.set_layers([k for k, b in boxes.items() if b.value])

        for b in boxes.values():
            b.on_update(_toggle)
        size = gui.add_slider(
            "point size", min=0.001, max=0.02, step=0.001, initial_value=self.point_size
        )
        dens = gui.add_slider(
            "flow every n-th point", min=1, max=32, step=1, initial_value=self.flow_stride
        )
        mov = gui.add_checkbox("flows of moving points only", self.moving_only)
        s.on_update(lambda _: self.set_frame(s.value))
        size.on_update(lambda _: self.set_display(point_size=size.value))
        dens.on_update(lambda _: self.set_display(flow_stride=dens.value))
        mov.on_update(lambda _: self.set_display(moving_only=mov.value))
        self._gui = {
            "frame": s,
            "play": play,
            "layers": boxes,
            "size": size,
            "density": dens,
            "moving": mov,
        }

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
            for h in g.values() if isinstance(g, dict) else [g]:
                h.remove()


def serve_clip(content: SceneContent, *, host: str = "127.0.0.1", port: int | None = None, **kw):
    """Start a live viser server (background thread; bound to 127.0.0.1 by default) showing
    ``content`` as switchable layers (`ClipScene`, overlay layout). Returns ``(server,
    ClipScene)``; `stop_quietly` (or ``server.stop()``) ends it. Open ``http://{host}:{port}`` or
    embed it with `show_live`."""
    server = quiet_viser_server(host, port)
    return server, ClipScene(server, content, **kw)


def clip_html(
    content: SceneContent,
    *,
    timeline: bool = True,
    step_seconds: float = 0.3,
    dark_mode: bool = False,
    layout: Layout | None = None,
    **kw,
) -> str:
    """A self-contained HTML page (works offline) of the clip; with ``timeline`` the frames play
    on the embedded viewer's timeline.

    A static page has no controls, so a content with a prediction is drawn side by side by
    default (ground truth, prediction, error, left to right, labelled); ``layout="overlay"`` with
    ``layers=[...]`` draws chosen layers in place instead. The camera opens framed on the scene.
    """
    layout = layout or ("side_by_side" if content.pred_flows is not None else "overlay")
    server = quiet_viser_server()
    try:
        scene = ClipScene(server, content, gui=False, layout=layout, **kw)
        ser = server.get_scene_serializer()
        if timeline:
            for t in range(1, content.num_steps):
                ser.insert_sleep(step_seconds)
                scene.set_frame(t)
                # a message queued after the serializer was created is recorded by it
        html = ser.as_html(dark_mode)
    finally:
        stop_quietly(server)
    return html


def embedded_scene(page: str) -> dict[str, dict]:
    """What a static viser page (`clip_html`, `robot_flows_html`) holds: the scene nodes its
    embedded viewer is sent, for tests and checks of what a page really shows.

    Returns:
        ``{name: {"type": the node's message type (e.g. "PointCloudMessage"), "points": the
        number of points or segment ends when it was created (0 for other nodes), "visible":
        its last visibility}}``.

    Raises:
        FormatError: the page holds no viser scene data.
    """
    import base64
    import re

    import msgspec
    import zstandard

    from pwkit.errors import FormatError

    m = re.search(r'__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', page)
    if m is None:
        raise FormatError("page: no window.__VISER_EMBED_DATA__ (not a viser static embed)")
    raw = base64.b64decode(m.group(1))
    inner = zstandard.ZstdDecompressor().decompress(
        raw[8:], max_output_size=int.from_bytes(raw[:8], "little")
    )
    n = int.from_bytes(inner[:8], "little")
    payload = msgspec.msgpack.decode(inner[8 : 8 + n])
    lengths = list(payload.get("binaryBufferLengths", []))
    nodes: dict[str, dict] = {}
    for entry in payload.get("messages", []):
        msg = entry[-1] if isinstance(entry, list | tuple) else entry
        if not (isinstance(msg, dict) and isinstance(msg.get("name"), str)):
            continue
        node = nodes.setdefault(msg["name"], {"type": None, "points": 0, "visible": True})
        if "props" in msg:
            node["type"] = msg.get("type")
            pts = msg["props"].get("points")
            if isinstance(pts, dict) and "__binary_index" in pts:
                item = int(np.dtype(pts.get("dtype", "<f4")).itemsize)
                node["points"] = lengths[int(pts["__binary_index"])] // (3 * item)
        if "visible" in msg:
            node["visible"] = bool(msg["visible"])
    return nodes


def _embed(page: str, height: int) -> None:
    """Display an offline HTML page in a notebook: one display, nothing returned (so the cell's
    last expression does not show it twice)."""
    import html as _html

    from IPython.display import HTML, display

    # a <div> wrapper: IPython warns about a bare <iframe> in HTML
    display(HTML(f'<div class="pwkit-embed"><iframe srcdoc="{_html.escape(page)}" '
                 f'style="width:100%;height:{int(height)}px;border:0"></iframe></div>'))  # fmt: skip


def show_clip(content: SceneContent, *, height: int = 500, **kw) -> None:
    """Display a static, offline embed of the clip in a notebook (an IFrame of `clip_html`,
    same keywords): ground truth, prediction and error side by side when there is a prediction.
    Displays once and returns None."""
    _embed(clip_html(content, **kw), height)


def show_live(server, *, height: int = 500) -> None:
    """Display a live viser server (`serve_clip`) in a notebook: an IFrame to its port on
    127.0.0.1. It stays alive until you stop it (`stop_quietly`) in a cell of its own."""
    from IPython.display import HTML, display

    url = f"http://{server.get_host()}:{server.get_port()}"
    display(HTML(f'<div class="pwkit-live"><iframe src="{url}" style="width:100%;height:{int(height)}px;border:0">'
                 "</iframe></div>"))  # fmt: skip


def robot_flows_html(
    points: np.ndarray,
    *,
    context: np.ndarray | None = None,
    max_lines: int = 150,
    step_seconds: float = 0.1,
    camera_position=None,
    look_at=None,
    port: int | None = None,
    dark_mode: bool = False,
) -> str:
    """A self-contained HTML page (works offline) of robot point flows played on a timeline.

    Draws the base frame, a flow line per step for about ``max_lines`` of the points (coloured by
    time, turbo), the points at the current step in magenta and, optionally, context points
    (e.g. the whole arm) in grey.

    Args:
        points: (T, N, 3) float32, m, robot base frame: one trajectory's robot points.
        context: optional (T, M, 3) points moving with them, drawn grey.
        max_lines: at most about this many flow lines (every k-th point).
        step_seconds: timeline time per step.
        camera_position / look_at: the initial view, m (default: framed on the points and
            the context over the whole trajectory, seen from the robot's right front).
        port: the temporary viser server's port on 127.0.0.1 (default: a free one).
        dark_mode: the viewer's theme.
    """
    P = np.asarray(points, np.float32)
    if P.ndim != 3 or P.shape[-1] != 3:
        from pwkit.errors import ShapeError

        raise ShapeError(f"points: expected (T, N, 3), got {P.shape}")
    T, N = P.shape[:2]
    server = quiet_viser_server("127.0.0.1", port)
    try:
        server.scene.set_up_direction("+z")
        if camera_position is None or look_at is None:
            every_pt = [P.reshape(-1, 3)] + (
                [np.asarray(context, np.float32).reshape(-1, 3)] if context is not None else []
            )
            frame_camera(
                server, np.concatenate(every_pt, 0), direction=(0.9, -1.0, 0.5), margin=1.05
            )
        else:
            server.initial_camera.position = tuple(camera_position)
            server.initial_camera.look_at = tuple(look_at)
        server.scene.add_frame("/base", axes_length=0.15, axes_radius=0.004)
        every = max(1, N // max(1, int(max_lines)))
        seg = np.stack([P[:-1, ::every], P[1:, ::every]], axis=2).reshape(-1, 2, 3)
        tcol = np.repeat(
            turbo(np.linspace(0, 1, max(T - 1, 1)))[: T - 1, None], P[:, ::every].shape[1], 1
        ).reshape(-1, 3)
        if len(seg):
            server.scene.add_line_segments(
                "/flows", seg, np.repeat(tcol[:, None], 2, 1), thickness=0.002
            )
        ctx = None
        if context is not None:
            C = np.asarray(context, np.float32)
            ctx = server.scene.add_point_cloud(
                "/context", C[0], colors=(150, 150, 150), point_size=0.004
            )
        cloud = server.scene.add_point_cloud("/points", P[0], colors=MAGENTA, point_size=0.004)
        ser = server.get_scene_serializer()
        for t in range(T):
            cloud.points = P[t]
            if ctx is not None:
                ctx.points = C[t]
            ser.insert_sleep(step_seconds)
        html = ser.as_html(dark_mode)
    finally:
        stop_quietly(server)
    return html


def show_robot_flows(points: np.ndarray, *, height: int = 450, **kw) -> None:
    """Display :func:`robot_flows_html` as a static, offline embed in a notebook (an IFrame);
    the same arguments. Displays once and returns None."""
    _embed(robot_flows_html(points, **kw), height)
