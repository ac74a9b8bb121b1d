"""Notebook widgets over `pwkit.viz`: a clip browser and a rollout (prediction) viewer.

Conventions: a widget is a handle with ``.value`` (the current selection), ``on_change(fn)``
(a decorator; ``fn(widget)`` runs after every change) and ``close()``; display it with
``display(w)`` or as the last expression of a cell. The 3D view is a static, offline viser embed
(re-rendered on change) unless ``live=True``, which starts a viser server on 127.0.0.1 and
shows it in an IFrame.
"""

from __future__ import annotations

import html as _html
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pwkit.data import keys as K


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img)
    return buf.tobytes() if ok else b""


def depth_to_rgb(depth: np.ndarray, *, vmax: float | None = None) -> np.ndarray:
    """(H, W) depth in m to a (H, W, 3) uint8 turbo image (0 = invalid shown black)."""
    from pwkit.viz import turbo

    d = np.asarray(depth, np.float32)
    valid = d > 0
    vmax = vmax or (float(np.percentile(d[valid], 99)) if valid.any() else 1.0)
    rgb = turbo(d / max(vmax, 1e-6))
    rgb[~valid] = 0
    return rgb


class _Handle:
    def __init__(self) -> None:
        self._callbacks: list[Callable] = []
        self.root: Any = None

    def on_change(self, fn: Callable) -> Callable:
        """Register ``fn(widget)`` to run after each change; returns ``fn`` (usable as decorator)."""
        self._callbacks.append(fn)
        return fn

    def _fire(self) -> None:
        for fn in list(self._callbacks):
            fn(self)

    def _ipython_display_(self) -> None:  # pragma: no cover - needs a frontend
        from IPython.display import display

        display(self.root)

    def close(self) -> None:
        """Close the widgets (and a live server, if any)."""
        srv = getattr(self, "_server", None)
        if srv is not None:
            srv.stop()
            self._server = None
        if self.root is not None:
            self.root.close()


class ClipBrowser(_Handle):
    """Browse clips of one or more datasets: choose dataset, clip, cameras and frame; shows the
    3D view and each camera's RGB and depth.

    Args:
        sources: a WDS root / shard / H5 file, a list of them, a ``{name: source}`` dict, or a
            list of raw sample dicts.
        max_clips: clips listed per dataset (the first ones).
        live: show a live viser server (127.0.0.1) instead of static embeds.
        height: height of the 3D view, px.
        robot_surface: ``raw -> (points, normals)`` for robot points (default: the Franka model
            when it loads).
    """

    def __init__(
        self,
        sources: Any,
        *,
        max_clips: int = 50,
        live: bool = False,
        height: int = 420,
        robot_surface: Callable | None = None,
        render_3d: bool = True,
    ):
        super().__init__()
        import ipywidgets as W

        self.live, self.height, self.robot_surface, self.render_3d = live, height, robot_surface, render_3d
        self._server = None
        self._scene = None
        self.datasets = self._load_sources(sources, max_clips)
        if not self.datasets or not any(self.datasets.values()):
            from pwkit.errors import ConfigError

            raise ConfigError(f"ClipBrowser: no clips found in {sources!r}")
        names = list(self.datasets)
        self.w_dataset = W.Dropdown(options=names, value=names[0], description="dataset")
        self.w_clip = W.Dropdown(description="clip")
        self.w_cams = W.SelectMultiple(description="cameras", rows=3)
        self.w_frame = W.IntSlider(description="frame", min=0, max=10, value=0)
        self.w_view = W.HTML()
        self.w_images = W.HBox()
        self.w_info = W.HTML()
        self.root = W.VBox([W.HBox([self.w_dataset, self.w_clip]), W.HBox([self.w_cams, self.w_frame]),
                            self.w_info, self.w_view, self.w_images])  # fmt: skip
        self._busy = False
        self.w_dataset.observe(lambda ch: self._on_dataset(), names="value")
        self.w_clip.observe(lambda ch: self._on_clip(), names="value")
        self.w_cams.observe(lambda ch: self._render(), names="value")
        self.w_frame.observe(lambda ch: self._on_frame(), names="value")
        self._on_dataset()

    @staticmethod
    def _load_sources(sources: Any, max_clips: int) -> dict[str, list[dict]]:
        from pwkit.data import iter_h5_clips, iter_wds_samples

        def load(src) -> list[dict]:
            if isinstance(src, dict) and K.KEY in src:
                return [src]
            if isinstance(src, (list, tuple)) and src and isinstance(src[0], dict):
                return list(src)[:max_clips]
            p = Path(src)
            it = iter_h5_clips(p) if p.suffix in (".h5", ".hdf5") else iter_wds_samples(p)
            out = []
            for s in it:
                out.append(s)
                if len(out) >= max_clips:
                    break
            return out

        if isinstance(sources, dict) and K.KEY not in sources:
            return {str(k): load(v) for k, v in sources.items()}
        if isinstance(sources, (list, tuple)) and sources and isinstance(sources[0], dict):
            return {"clips": load(sources)}
        if isinstance(sources, (list, tuple)):
            return {Path(s).name: load(s) for s in sources}
        return {Path(sources).name if not isinstance(sources, dict) else "clip": load(sources)}

    # -- state ---------------------------------------------------------------------------------
    @property
    def sample(self) -> dict:
        """The selected raw sample."""
        return self.datasets[self.w_dataset.value][self.w_clip.index or 0]

    @property
    def value(self) -> dict:
        """``{"dataset", "clip", "cameras", "frame"}`` of the current selection."""
        return {"dataset": self.w_dataset.value, "clip": self.w_clip.value, "cameras": list(self.w_cams.value),
                "frame": int(self.w_frame.value)}  # fmt: skip

    @value.setter
    def value(self, v: dict) -> None:
        self._busy = True
        try:
            if "dataset" in v:
                self.w_dataset.value = v["dataset"]
            if "clip" in v:
                self.w_clip.value = v["clip"]
            if "cameras" in v:
                self.w_cams.value = tuple(v["cameras"])
        finally:
            self._busy = False
        if "frame" in v:
            self.w_frame.value = int(v["frame"])
        self._render()

    # -- events --------------------------------------------------------------------------------
    def _on_dataset(self) -> None:
        clips = self.datasets[self.w_dataset.value]
        keys = [s[K.KEY] for s in clips]
        self._busy = True
        self.w_clip.options = keys
        self.w_clip.value = keys[0]
        self._busy = False
        self._on_clip()

    def _on_clip(self) -> None:

        if self._busy:
            return
        s = self.sample
        cams = [c for c in K.camera_names(s) if f"{c}_{K.SCENE_FLOWS}" in s]
        self._busy = True
        self.w_cams.options = cams
        self.w_cams.value = tuple(cams)
        T = int(np.asarray(s[f"{cams[0]}_{K.SCENE_FLOWS}"]).shape[0]) if cams else 1
        self.w_frame.max = max(T - 1, 0)
        self.w_frame.value = 0
        self._busy = False
        self._render()

    def _on_frame(self) -> None:
        if self._busy:
            return
        if self._scene is not None and self.live:
            self._scene.set_frame(self.w_frame.value)
            self._fire()
        else:
            self._render()

    def content(self):
        """The `pwkit.viz.SceneContent` of the current selection."""
        from pwkit.viz import content_from_sample

        s = self.sample
        surf = self.robot_surface(s) if self.robot_surface is not None else None
        return content_from_sample(s, cameras=list(self.w_cams.value) or None, robot_surface=surf)

    def _render(self) -> None:
        if self._busy:
            return
        import ipywidgets as W

        c = self.content()
        mv = c.moving()
        self.w_info.value = (
            f"<b>{_html.escape(c.key)}</b>: {c.flows.shape[1]} points, {int(mv.sum())} moving (&gt; 1 cm), "
            f"T = {c.num_steps}, cameras {', '.join(x.name for x in c.cameras)}"
        )
        if self.render_3d:
            self._render_3d(c)
        imgs = []
        for cam in c.cameras:
            items = []
            if cam.rgb is not None:
                items.append(W.Image(value=_png(cam.rgb), format="png", width=240))
            if cam.depth is not None:
                items.append(W.Image(value=_png(depth_to_rgb(cam.depth)), format="png", width=240))
            imgs.append(W.VBox([W.Label(cam.name), *items]))
        self.w_images.children = imgs
        self._fire()

    def _render_3d(self, c) -> None:
        from pwkit.viz import serve_clip

        if self.live:
            if self._server is None:
                self._server, self._scene = serve_clip(c)
            else:
                self._scene.remove()
                from pwkit.viz import ClipScene

                self._scene = ClipScene(self._server, c)
            self._scene.set_frame(self.w_frame.value)
            url = f"http://127.0.0.1:{self._server.get_port()}"
            self.w_view.value = f'<iframe src="{url}" style="width:100%;height:{self.height}px;border:0"></iframe>'
        else:
            page = _scene_html(c, "gt", int(self.w_frame.value))
            self.w_view.value = (
                f'<iframe srcdoc="{_html.escape(page)}" style="width:100%;height:{self.height}px;border:0"></iframe>'
            )


class RolloutViewer(_Handle):
    """Prediction vs ground truth of prepared samples: a viser view with a GT / prediction /
    error toggle, a frame slider, per-step mean error and the error colouring.

    Args:
        batch: a collated batch (or one prepared sample) with ``gt_scene_flows``.
        pred_flows: (B, T, N, 3) (or (T, N, 3)) predicted positions, e.g. model ``scene_flows``.
        live: live viser server instead of static embeds.
    """

    def __init__(self, batch: dict, pred_flows, *, live: bool = False, height: int = 420, render_3d: bool = True):
        super().__init__()
        import ipywidgets as W

        self.batch, self.pred, self.live, self.height, self.render_3d = batch, pred_flows, live, height, render_3d
        self._server = None
        self.batched = isinstance(batch.get(K.KEY), list)
        n = len(batch[K.KEY]) if self.batched else 1
        keys = list(batch[K.KEY]) if self.batched else [batch[K.KEY]]
        self.w_item = W.Dropdown(options=list(zip(keys, range(n), strict=True)), value=0, description="sample")
        self.w_mode = W.ToggleButtons(options=["gt", "pred", "error"], value="error", description="show")
        self.w_frame = W.IntSlider(description="frame", min=0, max=10, value=10)
        self.w_stats = W.HTML()
        self.w_view = W.HTML()
        self.root = W.VBox([W.HBox([self.w_item, self.w_mode]), self.w_frame, self.w_stats, self.w_view])
        for w in (self.w_item, self.w_mode, self.w_frame):
            w.observe(lambda ch: self._render(), names="value")
        self._render()

    @property
    def value(self) -> dict:
        """``{"index", "mode", "frame"}``."""
        return {"index": int(self.w_item.value), "mode": self.w_mode.value, "frame": int(self.w_frame.value)}

    @value.setter
    def value(self, v: dict) -> None:
        if "index" in v:
            self.w_item.value = int(v["index"])
        if "mode" in v:
            self.w_mode.value = v["mode"]
        if "frame" in v:
            self.w_frame.value = int(v["frame"])

    def content(self):
        from pwkit.viz import content_from_prepared

        return content_from_prepared(self.batch, pred_flows=self.pred, index=int(self.w_item.value) if self.batched else None)

    def errors(self) -> np.ndarray:
        """(T,) mean distance prediction to ground truth per step, m (current sample)."""
        c = self.content()
        return np.linalg.norm(c.pred_flows - c.flows, axis=-1).mean(-1)

    def _render(self) -> None:
        from pwkit.viz import ClipScene, serve_clip

        c = self.content()
        self.w_frame.max = c.num_steps - 1
        err = self.errors()
        self.w_stats.value = "mean error per step [mm]: " + ", ".join(f"{1000 * e:.1f}" for e in err)
        if self.render_3d:
            if self.live:
                if self._server is None:
                    self._server, self._scene = serve_clip(c)
                else:
                    self._scene.remove()
                    self._scene = ClipScene(self._server, c)
                self._scene.set_mode(self.w_mode.value)
                self._scene.set_frame(self.w_frame.value)
                url = f"http://127.0.0.1:{self._server.get_port()}"
                self.w_view.value = f'<iframe src="{url}" style="width:100%;height:{self.height}px;border:0"></iframe>'
            else:
                page = _scene_html(c, self.w_mode.value, self.w_frame.value)
                self.w_view.value = f'<iframe srcdoc="{_html.escape(page)}" style="width:100%;height:{self.height}px;border:0"></iframe>'
        self._fire()


def _scene_html(content, mode: str, frame: int) -> str:
    """A static embed of one frame in a given mode."""
    from pwkit.viz import ClipScene, quiet_viser_server, stop_quietly

    server = quiet_viser_server()  # no banner or "Server stopped" in the notebook
    try:
        scene = ClipScene(server, content, gui=False)
        scene.set_mode(mode)  # type: ignore[arg-type]
        scene.set_frame(frame)
        return server.get_scene_serializer().as_html()
    finally:
        stop_quietly(server)


__all__ = ["ClipBrowser", "RolloutViewer", "depth_to_rgb"]
