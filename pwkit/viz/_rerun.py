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
            rec.log(f"{ent}/depth", rr.DepthImage(np.asarray(cam.depth, np.float32), meter=1.0), static=True)
    mask = content.moving() if moving_only else None
    for t in range(content.num_steps):
        rec.set_time("step", sequence=t)
        rec.log("world/scene", rr.Points3D(content.flows[t], colors=content.colors, radii=0.002))
        seg, col = flow_segments(content.flows, upto=t, stride=flow_stride, mask=mask)
        rec.log("world/flows", rr.LineStrips3D(seg, colors=col[:, 0], radii=0.0007))
        if content.pred_flows is not None:
            rec.log("world/pred", rr.Points3D(content.pred_flows[t], colors=content.colors, radii=0.002))
        if content.robot is not None:
            rec.log("world/robot", rr.Points3D(content.robot[min(t, content.robot.shape[0] - 1)], colors=MAGENTA, radii=0.0025))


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


def rerun_notebook(rec, *, width: int | None = None, height: int = 500):
    """Show a recording in the rerun notebook viewer, configured to work offline."""
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    return rec.notebook_show(width=width, height=height)
