"""Click masks: SAM2 adapter (local weights only, clear errors), its fallback to region growing,
and the image-mask -> scene-points math on a rendered-like synthetic camera."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.control import ClickSegmenter, Sam2Segmenter, points_in_image_mask, sam2_weights_present
from pwkit.errors import ConfigError


def _camera():
    """A camera 1 m above the origin looking down; a box (0.1 m high) at the centre of the image."""
    W, H, f = 64, 48, 60.0
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    T_world_cam = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1]])
    T_cam_world = np.linalg.inv(T_world_cam)
    v, u = np.mgrid[0:H, 0:W]
    box = (np.abs(u - W / 2) < 6) & (np.abs(v - H / 2) < 6)
    depth = np.where(box, 0.9, 1.0)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[box] = (220, 40, 40)
    # back-project every pixel: the scene points
    z = depth.reshape(-1)
    x = (u.reshape(-1) - W / 2) / f * z
    y = (v.reshape(-1) - H / 2) / f * z
    pts_cam = np.stack([x, y, z, np.ones_like(z)], 1)
    pts = (T_world_cam @ pts_cam.T).T[:, :3]
    cam = {"rgb": rgb, "depth": depth, "intrinsic": K, "extrinsic": T_cam_world}
    return cam, pts, box.reshape(-1)


class _ColourMask:
    """Stands in for SAM2: the pixels of the clicked pixel's colour."""

    def __init__(self):
        self.calls = []

    def mask(self, rgb, uv):
        self.calls.append(uv)
        u, v = int(round(uv[0])), int(round(uv[1]))
        return np.all(rgb == rgb[v, u], axis=-1)


def test_points_in_image_mask_selects_the_masked_and_visible_points():
    cam, pts, box = _camera()
    inside = points_in_image_mask(
        pts, box.reshape(cam["depth"].shape), cam["intrinsic"], cam["extrinsic"], cam["depth"]
    )
    assert inside.sum() == box.sum() and np.array_equal(inside, box)
    hidden = pts[box] - [0.0, 0.0, 0.05]  # under the box top: inside the mask, but not seen
    assert not points_in_image_mask(hidden, box.reshape(cam["depth"].shape), cam["intrinsic"],
                                    cam["extrinsic"], cam["depth"]).any()  # fmt: skip


def test_click_segmenter_uses_the_image_mask_of_the_clicked_pixel():
    cam, pts, box = _camera()
    fake = _ColourMask()
    seg = ClickSegmenter([cam], image_segmenter=fake)
    assert seg.available and seg.name == "_ColourMask"
    seed = int(np.flatnonzero(box)[5])
    idx = seg(pts, seed)
    assert set(idx) == set(np.flatnonzero(box)) and len(fake.calls) == 1
    # the pickable mask is applied; a point no camera sees gives None (the caller grows a region)
    allowed = np.zeros(len(pts), bool)
    allowed[np.flatnonzero(box)[:10]] = True
    assert set(seg(pts, seed, allowed)) == set(np.flatnonzero(box)[:10])
    far = np.concatenate([pts, [[5.0, 5.0, 0.0]]])
    assert seg(far, len(pts)) is None


def test_without_sam2_auto_falls_back_to_region_growing(monkeypatch, tmp_path):
    monkeypatch.delenv("PWKIT_SAM2_CHECKPOINT", raising=False)
    cam, pts, _ = _camera()
    seg = ClickSegmenter([cam], method="auto")
    assert not sam2_weights_present() and not seg.available and seg.name == "region growing"
    assert seg(pts, 0) is None
    assert ClickSegmenter([cam], method="region", image_segmenter=_ColourMask()).available is False
    # weights configured but the file absent: still region growing under "auto"
    monkeypatch.setenv("PWKIT_SAM2_CHECKPOINT", str(tmp_path / "missing.pt"))
    assert not ClickSegmenter([cam]).available


def test_sam2_adapter_errors_name_what_is_missing(monkeypatch, tmp_path):
    monkeypatch.delenv("PWKIT_SAM2_CHECKPOINT", raising=False)
    with pytest.raises(ConfigError, match="no SAM2 weights given.*PWKIT_SAM2_CHECKPOINT"):
        Sam2Segmenter()
    missing = tmp_path / "sam2.1_hiera_tiny.pt"
    with pytest.raises(ConfigError, match="SAM2 weights not found at .*sam2.1_hiera_tiny.pt"):
        Sam2Segmenter(missing)
    cam, _, _ = _camera()
    with pytest.raises(ConfigError, match="not found"):
        ClickSegmenter(
            [cam], method="sam2", checkpoint=missing
        )  # asked for SAM2 explicitly: an error
    with pytest.raises(ConfigError, match="method 'sam3' unknown"):
        ClickSegmenter([cam], method="sam3")


def test_sam2_adapter_without_the_package_says_how_to_install(monkeypatch, tmp_path):
    import sys

    from pwkit.errors import OptionalDependencyError

    weights = tmp_path / "sam2.1_hiera_tiny.pt"
    weights.write_bytes(b"not used")
    # a None entry makes every import of sam2 fail, importlib.import_module's too (patching
    # builtins.__import__ missed that one and passed only while sam2 was not installed)
    for name in [m for m in sys.modules if m == "sam2" or m.startswith("sam2.")] + ["sam2"]:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(OptionalDependencyError, match=r"pwkit\[sam2\]"):
        Sam2Segmenter(weights)
