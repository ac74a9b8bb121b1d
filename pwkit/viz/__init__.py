"""pwkit.viz: 3D views of clips and predictions (viser, rerun) and matplotlib plots.

Conventions: build a `SceneContent` (`content_from_sample` for stored clips in their world
frame, `content_from_prepared` for pipeline outputs / batches with an optional prediction), then
view it: `show_clip` (static offline notebook embed with a timeline; ground truth, prediction
and error side by side), `serve_clip` + `show_live` (live viser server on 127.0.0.1, the layers
switched in its panel), `log_clip_rerun` (``.rrd``) / `rerun_notebook` (the offline rerun
notebook viewer, logged after it is attached). Views open framed on the scene (`frame_camera`)
and print nothing (`quiet_viser_server` / `stop_quietly`); `embedded_scene` lists what a static
page holds. Robot point flows alone
(a trajectory's gripper points, notebook 00): `show_robot_flows` / `robot_flows_html`.
`free_port` gives an unused local port for a viser server. viser and rerun load on first use.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

from ._content import CameraContent as CameraContent
from ._content import SceneContent as SceneContent
from ._content import content_from_prepared as content_from_prepared
from ._content import content_from_sample as content_from_sample
from ._content import error_colors as error_colors
from ._content import flow_segments as flow_segments
from ._content import turbo as turbo
from ._text import describe_value as describe_value

_LAZY = {
    "ClipScene": "._viser",
    "serve_clip": "._viser",
    "show_clip": "._viser",
    "clip_html": "._viser",
    "free_port": "._viser",
    "frame_camera": "._viser",
    "focus_points": "._viser",
    "embedded_scene": "._viser",
    "quiet_viser_server": "._viser",
    "stop_quietly": "._viser",
    "show_live": "._viser",
    "RerunView": "._rerun",
    "robot_flows_html": "._viser",
    "show_robot_flows": "._viser",
    "log_clip_rerun": "._rerun",
    "rerun_notebook": "._rerun",
    "plot_flow_histogram": "._plots",
    "plot_cameras": "._plots",
    "flow_magnitudes": "._plots",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "CameraContent",
    "SceneContent",
    "content_from_prepared",
    "content_from_sample",
    "error_colors",
    "flow_segments",
    "turbo",
    "describe_value",
    *_LAZY,
]
