"""Rerun logging of the same view content (``.rrd`` files and the offline notebook viewer).

Conventions: timeline ``step`` (sequence 0..T-1); entities ``world/scene`` (points in colour),
``world/flows`` (turbo time-coloured strips up to the step), ``world/robot`` (magenta),
``world/cameras/<name>`` (pinhole + image, camera-to-world transform); prediction under
``world/pred`` when present. The notebook viewer is configured with
``RERUN_NOTEBOOK_ASSET=inline`` so it works without network access.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._content import MAGENTA, SceneContent, flow_segments


def _log(rec, content: SceneContent, *, flow_stride: int, moving_only: bool) -> None:
    import rerun as rr

    for cam in content.cameras:
        T = cam.T_world_cam
        ent = f"world/cameras/{cam.name}"
        rec.log(ent, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
        H, W = cam.rgb.shape[:2] if cam.rgb is not None else (180, 320)
        rec.log(ent, rr.Pinhole(image_from_camera=cam.K, width=W, height=H), static=True)
        if cam.rgb is not None:
            rec.log(f"{ent}/rgb", rr.Image(cam.rgb), static=True)
        if cam.depth is not None:
            rec.log(
                f"{ent}/depth",
                rr.DepthImage(np.asarray(cam.depth, np.float32), meter=1.0),
                static=True,
            )
    mask = content.moving() if moving_only else None
    for t in range(content.num_steps):
        rec.set_time("step", sequence=t)
        rec.log("world/scene", rr.Points3D(content.flows[t], colors=content.colors, radii=0.002))
        seg, col = flow_segments(content.flows, upto=t, stride=flow_stride, mask=mask)
        rec.log("world/flows", rr.LineStrips3D(seg, colors=col[:, 0], radii=0.0007))
        if content.pred_flows is not None:
            rec.log(
                "world/pred", rr.Points3D(content.pred_flows[t], colors=content.colors, radii=0.002)
            )
        if content.robot is not None:
            rec.log(
                "world/robot",
                rr.Points3D(
                    content.robot[min(t, content.robot.shape[0] - 1)], colors=MAGENTA, radii=0.0025
                ),
            )


def log_clip_rerun(
    content: SceneContent,
    path: str | os.PathLike | None = None,
    *,
    flow_stride: int = 4,
    moving_only: bool = True,
    application_id: str = "pwkit",
):
    """Log a clip to a new rerun recording; write it to ``path`` (``.rrd``) when given.

    Returns:
        The ``rerun.RecordingStream`` (show it with `rerun_notebook`).
    """
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=content.key or None)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    else:
        rec.memory_recording()
    _log(rec, content, flow_stride=flow_stride, moving_only=moving_only)
    rec.flush()
    return rec


class RerunView:
    """The rerun notebook viewer showing one clip (made by `rerun_notebook`).

    Attributes:
        viewer: the ``rerun.notebook.Viewer``.
        recording: the ``rerun.RecordingStream`` logged into it.
        events: the viewer's events so far (e.g. its ``RecordingOpenEvent`` once the page has
            loaded the data), as ``rerun.notebook.ViewerEvent`` objects.
    """

    def __init__(self, viewer, recording) -> None:
        self.viewer, self.recording = viewer, recording
        self.events: list = []
        viewer.on_event(self.events.append)

    @property
    def ready(self) -> bool:
        """Whether the page's viewer has loaded and been sent the logged data."""
        inner = getattr(self.viewer, "_viewer", None)
        return bool(getattr(inner, "_ready", False))

    def __repr__(self) -> str:
        return f"RerunView(ready={self.ready}, events={len(self.events)})"


def _import_notebook_viewer():
    """Import ``rerun.notebook`` configured for offline use (``RERUN_NOTEBOOK_ASSET=inline``),
    without its loading message."""
    import contextlib
    import io
    import sys

    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    asset = sys.modules.get("rerun_notebook")
    if asset is not None and getattr(asset, "ASSET_ENV", "inline") != "inline":
        from pwkit.errors import ConfigError

        raise ConfigError(
            f"rerun_notebook was imported with RERUN_NOTEBOOK_ASSET={asset.ASSET_ENV!r}: the viewer would "
            "load from the network; restart the kernel, or set RERUN_NOTEBOOK_ASSET=inline before importing it"
        )
    with contextlib.redirect_stdout(io.StringIO()):
        import rerun.notebook as rn
    return rn


def rerun_notebook(
    content: SceneContent,
    *,
    width: int | None = None,
    height: int = 500,
    flow_stride: int = 4,
    moving_only: bool = True,
    application_id: str = "pwkit",
) -> RerunView:
    """Show a clip in the rerun notebook viewer, offline (``RERUN_NOTEBOOK_ASSET=inline``).

    The viewer is displayed first and the clip is logged into its own recording afterwards, so
    the viewer receives the data (a recording written to a file before the viewer attaches
    leaves it on rerun's welcome page). The data reaches the page when it has loaded the viewer
    (at the end of the cell). For an ``.rrd`` file use `log_clip_rerun`.

    Returns:
        A `RerunView` (``.events`` shows what the page reported back).
    """
    import rerun as rr

    rn = _import_notebook_viewer()
    rec = rr.RecordingStream(application_id, recording_id=(content.key or "clip") + "-notebook")
    viewer = rn.Viewer(width=width, height=height, recording=rec, use_global_recording=False)
    view = RerunView(viewer, rec)
    viewer.display()
    _log(rec, content, flow_stride=flow_stride, moving_only=moving_only)
    rec.flush()
    return view
