"""pwkit.annotate: recorded DROID episode -> stereo depth -> extrinsics -> 2D tracks -> 3D point flows.

Every stage has a default that needs no weights (OpenCV StereoSGBM, metadata extrinsics refined
against robot depth, chained DIS optical flow) and an adapter for the learned model of the
release (FoundationStereo, VGGT, CoTracker3) that loads local weights when configured.
The extrinsics stage's helpers are public too: :func:`refinement_frames` (which frames it fits)
and :func:`robot_points_world` (whole-robot surface points at joint configurations).

Conventions: world = robot base, metres; extrinsics world-to-camera 4x4 (OpenCV axes); the
annotation timeline is 7.5 Hz; clips are 11 frames; output clips follow the released H5 layout.

At dataset scale :func:`annotate_batch` runs episodes on local processes (``workers``) or Ray
(``ray_address``), resumably, and :func:`write_annotated_shards` turns the finished episodes into
released-layout WebDataset shards with their split manifest.
"""

from __future__ import annotations

from ._batch import write_annotated_shards as write_annotated_shards
from ._clips import ClipConfig as ClipConfig
from ._clips import ClipSpec as ClipSpec
from ._clips import slice_clips as slice_clips
from ._depth import FoundationStereoConfig as FoundationStereoConfig
from ._depth import FoundationStereoDepth as FoundationStereoDepth
from ._depth import SGBMConfig as SGBMConfig
from ._depth import SGBMDepth as SGBMDepth
from ._depth import disparity_to_depth as disparity_to_depth
from ._depth import make_depth_estimator as make_depth_estimator
from ._depth import refine_disparity as refine_disparity
from ._extrinsics import RefineConfig as RefineConfig
from ._extrinsics import RefinementResult as RefinementResult
from ._extrinsics import VGGTConfig as VGGTConfig
from ._extrinsics import VGGTInitializer as VGGTInitializer
from ._extrinsics import perturb_extrinsic as perturb_extrinsic
from ._extrinsics import pose_error as pose_error
from ._extrinsics import refine_extrinsics as refine_extrinsics
from ._extrinsics import refinement_frames as refinement_frames
from ._extrinsics import robot_points_world as robot_points_world
from ._io import AnnotationEpisode as AnnotationEpisode
from ._io import load_episode as load_episode
from ._lift import LiftConfig as LiftConfig
from ._metrics import depth_abs_rel as depth_abs_rel
from ._metrics import track_errors_vs_truth as track_errors_vs_truth
from ._metrics import two_view_f1 as two_view_f1
from ._pipeline import AnnotateConfig as AnnotateConfig
from ._pipeline import EpisodeResult as EpisodeResult
from ._pipeline import annotate_batch as annotate_batch
from ._pipeline import annotate_episode as annotate_episode
from ._tracking import CoTrackerAdapter as CoTrackerAdapter
from ._tracking import CoTrackerConfig as CoTrackerConfig
from ._tracking import FlowTracker as FlowTracker
from ._tracking import TrackConfig as TrackConfig
from ._tracking import make_tracker as make_tracker

__all__ = [
    "AnnotateConfig",
    "AnnotationEpisode",
    "ClipConfig",
    "ClipSpec",
    "CoTrackerAdapter",
    "CoTrackerConfig",
    "EpisodeResult",
    "FlowTracker",
    "FoundationStereoConfig",
    "FoundationStereoDepth",
    "LiftConfig",
    "RefineConfig",
    "RefinementResult",
    "SGBMConfig",
    "SGBMDepth",
    "TrackConfig",
    "VGGTConfig",
    "VGGTInitializer",
    "annotate_batch",
    "annotate_episode",
    "depth_abs_rel",
    "disparity_to_depth",
    "refine_disparity",
    "load_episode",
    "make_depth_estimator",
    "make_tracker",
    "perturb_extrinsic",
    "pose_error",
    "refine_extrinsics",
    "refinement_frames",
    "robot_points_world",
    "slice_clips",
    "track_errors_vs_truth",
    "two_view_f1",
    "write_annotated_shards",
]
