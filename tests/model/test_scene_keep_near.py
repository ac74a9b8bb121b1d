"""scene_from_cameras keeps the neighbourhood of given points (clicked object points) under the cap."""

from __future__ import annotations

import numpy as np
import torch

from pwkit.model._inputs import scene_from_cameras


def _camera():
    h, w = 120, 160
    K = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    depth = np.full((h, w), 1.0, np.float32)
    depth[60:63, 80:83] = 0.9  # a small object 10 cm in front of a wall
    rgb = np.zeros((h, w, 3), np.uint8)
    return {"rgb": rgb, "depth": depth, "intrinsic": K, "extrinsic": np.eye(4)}


def test_keep_near_survives_the_point_cap_and_respects_it():
    cam = _camera()
    obj = np.array([[0.0, 0.0, 0.9]])  # the pixel at the principal point, on the object
    full = scene_from_cameras([cam], grid_size=0.015, max_points=10**6)
    assert len(full.points) > 1000
    for seed in range(5):
        s = scene_from_cameras([cam], grid_size=0.015, max_points=40, seed=seed, keep_near=obj)
        assert len(s.points) == 40
        assert (torch.cdist(s.points.float(), torch.as_tensor(obj, dtype=torch.float32)) <= 0.015).any()
    # without it the tiny object is usually gone
    lost = [not (torch.cdist(scene_from_cameras([cam], grid_size=0.015, max_points=40, seed=k).points.float(),
                             torch.as_tensor(obj, dtype=torch.float32)) <= 0.015).any() for k in range(5)]
    assert sum(lost) >= 3
