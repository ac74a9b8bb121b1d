"""pwkit: PointWorld-style 3D world models for robot manipulation.

Conventions (see DESIGN.md): metres, radians, seconds; poses `[x, y, z, qx, qy, qz, qw]`
(scalar-last) or 4x4; extrinsics world-to-camera in the OpenCV convention; world = robot base.
`import pwkit` stays light: heavy subpackages (torch, mujoco) load on first use.
"""

from __future__ import annotations

import os as _os

__version__ = "0.1.0"

# pwkit uses Open3D for geometry only; in a notebook its import would print a banner and start
# a WebRTC viewer backend (set the variable yourself to keep Open3D's Jupyter viewer).
_os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")

# Heavy entry points load on first use, so `import pwkit` stays light.
from pwkit._lazy import lazy_getattr  # noqa: E402

__getattr__ = lazy_getattr(
    __name__, {"WorldModel": ".model.api", "load_model": "._load", "MODEL_NAMES": "._load"}
)

__all__ = ["MODEL_NAMES", "WorldModel", "__version__", "load_model"]
