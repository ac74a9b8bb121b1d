"""pwkit.data: released clip formats (H5, WebDataset), preprocessing, features, collate, loaders.

Conventions: a "raw sample" is the flat dict of one clip exactly as stored in a released shard
(``__key__``, ``camera_{i}_scene_flows`` (T, N, 3) float16, ..., ``gripper_pose`` (T, 7) wrist
pose), key names in `pwkit.data._keys`; the
feature layouts, horizons and feature maths shared with the model in `pwkit.data._contract`. World = robot base, metres; extrinsics world-to-camera.
Heavy parts (torch) load on first use.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

from . import _keys as keys
from ._contract import CONTEXT_HORIZON as CONTEXT_HORIZON
from ._contract import FEATURE_DIMS as FEATURE_DIMS
from ._contract import NUM_STEPS as NUM_STEPS
from ._contract import PRED_HORIZON as PRED_HORIZON
from ._contract import FeatureLayout as FeatureLayout
from ._contract import feature_layout as feature_layout
from ._contract import flow_derivatives as flow_derivatives
from ._contract import num_grippers_for as num_grippers_for
from ._contract import robot_distances as robot_distances
from ._contract import robot_features as robot_features
from ._contract import scene_features as scene_features
from ._integrity import IntegrityReport as IntegrityReport
from ._integrity import check_integrity as check_integrity
from ._io_h5 import clip_keys_h5 as clip_keys_h5
from ._io_h5 import iter_h5_clips as iter_h5_clips
from ._io_h5 import read_clip_h5 as read_clip_h5
from ._io_h5 import write_clip_h5 as write_clip_h5
from ._io_h5 import write_h5_clips as write_h5_clips
from ._io_wds import iter_wds_samples as iter_wds_samples
from ._io_wds import list_shards as list_shards
from ._io_wds import read_metadata as read_metadata
from ._io_wds import write_wds_shards as write_wds_shards
from ._schema import depth_to_mm as depth_to_mm
from ._schema import quantize_normals as quantize_normals
from ._schema import validate_sample as validate_sample

_LAZY = {
    "Clip": "._clip",
    "CameraView": "._clip",
    "decode_sample": "._pipeline",
    "prepare_sample": "._pipeline",
    "PipelineConfig": "._pipeline",
    "robot_points_from_embodiment": "._pipeline",
    "collate": "._collate",
    "NormStats": "._norm_stats",
    "compute_norm_stats": "._norm_stats",
    "load_norm_stats": "._norm_stats",
    "save_norm_stats": "._norm_stats",
    "WdsClipDataset": "._loader",
    "make_dataloader": "._loader",
    "convert_h5_to_wds": "._convert",
    "load_manifest": "._convert",
    "synthetic_clip": "._synthetic",
    "synthetic_robot_surface": "._synthetic",
    "centred_to_world": "._frames",
    "RectifiedStereo": "._zed",
    "ZedCalibration": "._zed",
    "read_zed_calibration": "._zed",
    "rectify_zed": "._zed",
    "iter_svo": "._svo",
    "svo_calibration": "._svo",
    "world_to_centred": "._frames",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "CONTEXT_HORIZON",
    "FEATURE_DIMS",
    "FeatureLayout",
    "NUM_STEPS",
    "PRED_HORIZON",
    "feature_layout",
    "flow_derivatives",
    "num_grippers_for",
    "robot_distances",
    "robot_features",
    "scene_features",
    "IntegrityReport",
    "check_integrity",
    "clip_keys_h5",
    "depth_to_mm",
    "iter_h5_clips",
    "iter_wds_samples",
    "keys",
    "list_shards",
    "quantize_normals",
    "read_clip_h5",
    "read_metadata",
    "validate_sample",
    "write_clip_h5",
    "write_h5_clips",
    "write_wds_shards",
    *_LAZY,
]
