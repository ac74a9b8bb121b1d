"""Key-name constants shared across pwkit: on-disk clip keys and model-input field names.

Conventions: the on-disk names are those of the released PointWorld datasets (H5 clips and
WebDataset shards). A flat clip dict ("raw sample") holds per-camera arrays under
``camera_<name>_<modality>`` (for example ``camera_0_scene_flows``) and clip-level arrays under
their bare names (``joint_positions``). In a WebDataset shard each value is a tar member named
``<__key__>.<flat key>.<ext>`` with ``ext`` one of ``npy`` (``np.save`` bytes), ``jpg`` (the RGB
image) or ``pyd`` (a pickled dict / list, BEHAVIOR only).
"""

from __future__ import annotations

# ----------------------------------------------------------------------------- sample identity
KEY = "__key__"
"""The clip id: ``f"{uuid}-{clip_key}"`` (DROID clip keys are ``"start:end"`` frame ranges)."""
DOMAIN = "__domain__"

CAMERA_PREFIX = "camera_"

# ----------------------------------------------------------------------------- DROID per-camera
SCENE_FLOWS = "scene_flows"
"""(T, N, 3) float16, m, world frame."""
SCENE_COLORS = "scene_colors"
"""(T, N, 3) uint8 RGB."""
SCENE_NORMALS = "scene_normals"
"""(T, N, 3) int8, unit normal * 127."""
SCENE_VISIBILITY = "scene_visibility"
"""(T, N) bool."""
SCENE_DEPTH_VALID_MASK = "scene_depth_valid_mask"
"""(T, N) bool."""
INITIAL_RGB = "initial_rgb"
"""(180, 320, 3) uint8 RGB in memory; JPEG bytes on disk."""
INITIAL_DEPTH = "initial_depth"
"""(180, 320) uint16 mm on disk, 0 = invalid."""
INTRINSIC = "intrinsic"
"""(3, 3) float32 pinhole K at 320x180."""
EXTRINSIC = "extrinsic"
"""(4, 4) float32 world-to-camera, OpenCV axes."""

DROID_SCENE_KEYS = (SCENE_FLOWS, SCENE_COLORS, SCENE_NORMALS, SCENE_VISIBILITY, SCENE_DEPTH_VALID_MASK)
IMAGE_KEYS = (INITIAL_RGB, INITIAL_DEPTH, INTRINSIC, EXTRINSIC)
CAMERA_KEYS = DROID_SCENE_KEYS + IMAGE_KEYS

# ----------------------------------------------------------------------------- BEHAVIOR per-camera
LOCAL_SCENE_POINTS = "local_scene_points"
"""dict mesh -> (N_m, 3) float32 points in the mesh frame."""
LOCAL_SCENE_COLORS = "local_scene_colors"
"""dict mesh -> (N_m, 3) uint8."""
LOCAL_SCENE_NORMALS = "local_scene_normals"
"""dict mesh -> (N_m, 3) int8 (x127), mesh frame."""
SCENE_MESH_TRAJECTORIES = "scene_mesh_trajectories"
"""dict mesh -> (T, 7) float32 poses [x, y, z, qx, qy, qz, qw], mesh to world."""
BEHAVIOR_SCENE_KEYS = (LOCAL_SCENE_POINTS, LOCAL_SCENE_COLORS, LOCAL_SCENE_NORMALS, SCENE_MESH_TRAJECTORIES)

# ----------------------------------------------------------------------------- clip level
JOINT_POSITIONS = "joint_positions"
"""(T, 7) float32 rad (DROID Franka arm)."""
GRIPPER_POSITIONS = "gripper_positions"
"""(T,) float32: the Robotiq ``finger_joint`` angle in rad."""
GRIPPER_OPEN = "gripper_open"
"""(T, 1) bool."""
GRIPPER_POSE = "gripper_pose"
"""(T, 7) float32 WRIST pose [x, y, z, qx, qy, qz, qw] (panda_link8), world frame."""
DROID_CLIP_KEYS = (GRIPPER_OPEN, GRIPPER_POSE, JOINT_POSITIONS, GRIPPER_POSITIONS)

LEFT_GRIPPER_OPEN = "left_gripper_open"
LEFT_GRIPPER_POSE = "left_gripper_pose"
RIGHT_GRIPPER_OPEN = "right_gripper_open"
RIGHT_GRIPPER_POSE = "right_gripper_pose"
JOINT_NAMES = "joint_names"
BASE_POSE = "base_pose"
CLIP_ATTRIBUTES = "clip_attributes"
BEHAVIOR_CLIP_ATTRIBUTE_KEYS = (
    "clip_key", "num_frames", "num_scene_points", "has_transition", "any_object_moving",
    "gripper_moving", "has_gripper_state_change", "robot_nonbase_moving", "has_trunk_arm_collision",
    "has_left_gripper_finger_collision", "has_right_gripper_finger_collision",
    "max_object_pos_movement", "max_object_rot_movement", "max_gripper_pos_movement",
    "max_gripper_rot_movement", "max_joint_movement", "left_min_distance_to_moving_objects",
    "left_min_distance_to_all_objects", "right_min_distance_to_moving_objects",
    "right_min_distance_to_all_objects", "clip_complete",
)  # fmt: skip
"""BEHAVIOR clip attributes: H5 attributes of the clip group; ``clip_attributes.pyd`` in WDS."""
BEHAVIOR_CLIP_KEYS = (
    LEFT_GRIPPER_OPEN,
    LEFT_GRIPPER_POSE,
    RIGHT_GRIPPER_OPEN,
    RIGHT_GRIPPER_POSE,
    JOINT_POSITIONS,
    JOINT_NAMES,
    BASE_POSE,
)

# ----------------------------------------------------------------------------- WDS layout
WDS_EXT_NPY = "npy"
WDS_EXT_JPG = "jpg"
WDS_EXT_PYD = "pyd"
WDS_SPLITS = ("train", "test")
WDS_SHARD_PATTERN = "{split}-rank{rank:02d}-{index:06d}.tar"
"""Shard file name inside ``<root>/<split>/`` (the released converter's naming)."""
WDS_METADATA_PATTERN = "metadata_rank{rank}.json"
"""Per-rank metadata at the WDS root: ``{split: {"processed_count": n, ...}, "config": {...}}``."""
WDS_MIN_SHARD_BYTES = 1 << 20
"""The official loader ignores shard files smaller than this (1 MiB)."""

# ----------------------------------------------------------------------------- model inputs
SCENE_FLOWS_IN = "scene_flows"
SCENE_FEATURES = "scene_features"
ROBOT_FLOWS = "robot_flows"
ROBOT_FEATURES = "robot_features"
ROBOT_NORMALS = "robot_normals"
"""(T, Nr, 3) robot surface normals (pipeline working field, not a model input)."""
SCENE_EXISTS = "scene_exists"
ROBOT_EXISTS = "robot_exists"
POINT_WEIGHTS = "point_weights"
WEIGHTS_NORM = "weights_norm"
GT_SCENE_FLOWS = "gt_scene_flows"
GT_SCENE_FLOWS_RELATIVE = "gt_scene_flows_relative"
GT_SCENE_FLOWS_DELTA = "gt_scene_flows_delta"
GT_SCENE_FLOWS_DELTA_NORM = "gt_scene_flows_delta_norm"
SCENE_SELECTOR_GT = "scene_selector_gt"
SCENE_MOVED_MASK = "scene_moved_mask"
SCENE_STATIC_MASK = "scene_static_mask"
SCENE_SUPERVISED_MASK = "scene_supervised_mask"
SCENE_CONTEXT_MASK = "scene_context_mask"
SHIFT_AMOUNT = "__shift_amount__"
OUT_OF_BOUNDS = "__out_of_bounds__"
SCENE_EXCEEDS_MAX = "__scene_exceeds_max__"


def camera_key(camera: str | int, modality: str) -> str:
    """The flat key of a per-camera array: ``camera_key(0, "scene_flows") == "camera_0_scene_flows"``."""
    name = str(camera)
    if not name.startswith(CAMERA_PREFIX):
        name = CAMERA_PREFIX + name
    return f"{name}_{modality}"


def model_camera_key(index: int, modality: str) -> str:
    """The model-input key of the ``index``-th selected camera: ``cam0_initial_rgb``."""
    return f"cam{index}_{modality}"


def camera_names(sample: dict) -> list[str]:
    """Camera prefixes (``camera_0``, ...) present in a flat sample, sorted.

    A camera is any ``camera_*`` prefix of a ``*_initial_rgb``, ``*_scene_flows`` or
    ``*_local_scene_points`` key.
    """
    names = set()
    for key in sample:
        if not key.startswith(CAMERA_PREFIX):
            continue
        base = key.split(".", 1)[0]
        for suffix in (INITIAL_RGB, SCENE_FLOWS, LOCAL_SCENE_POINTS):
            tail = "_" + suffix
            if base.endswith(tail):
                names.add(base[: -len(tail)])
    return sorted(names)
