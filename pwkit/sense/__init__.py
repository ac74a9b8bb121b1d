"""pwkit.sense: cameras as calibrated RGB-D frames, camera-to-robot calibration, the model's scene.

What it gives:

- one interface, :class:`CameraSource` (``read()``, ``frames()``, a context manager), whose
  frames are :class:`RGBDFrame` s: colour (H, W, 3) uint8, depth (H, W) float32 m registered to
  the colour image, intrinsics ``K`` (3, 3), world-to-camera ``T_cam_world`` (4, 4), timestamp
  (s), serial and name, and the robot joints when the source knows them;
- its sources: :class:`SimCameraSource` (the cameras of :class:`pwkit.sim.TabletopEnv`),
  :class:`RealSenseSource` (Intel RealSense through ``pyrealsense2``, the ``realsense`` extra:
  a live camera or an SDK recording played back by the SDK) and :class:`RGBDFolderSource`
  (PNG colour, PNG depth in millimetres, JSON intrinsics and extrinsics); writers
  :func:`record_realsense` (a real SDK recording made with the SDK's software device, no
  camera needed: tests and sample data carry one) and :func:`write_rgbd_folder`. Depth comes
  from the sensor or from the stereo pair (infrared on a RealSense) through pwkit's stereo
  stage (``depth="stereo"``: ``pwkit.annotate`` SGBM, FoundationStereo with local weights);
- :func:`calibrate_camera` (and ``pwkit calibrate``): the camera's pose in the robot base from a
  few frames of the arm at known joints and a rough guess, by aligning the observed depth to the
  robot's surface (``pwkit.annotate.refine_extrinsics``); the result goes to the source's
  camera file (``camera.json`` in a folder, ``<name>.camera.json`` beside a recording);
- :func:`scene_points`: the model's scene from one or more frames: robot pixels removed by
  rendering the robot at its joints, a workspace crop, 1.5 cm voxels, at most 12000 points,
  the clicked object's neighbourhood always kept; :func:`model_observation` gives the same
  frames (robot and out-of-workspace depth invalidated) as the camera dicts a ``WorldModel`` reads.

Usage (a recorded RealSense file to a plan; a live camera is ``RealSenseSource(serial=...)``)::

    from pwkit.sense import RealSenseSource, scene_points
    with RealSenseSource("data/cam.db3") as cam:      # cam.camera.json holds the calibration
        frame = cam.read()
    scene = scene_points(frame, keep_near=clicked)   # clicked: (K, 3) points of the object
    # plan on scene.points with pwkit.plan, execute through pwkit.control

Calibrate first (the arm at a few joint configurations, each frame's joints in the frames file)::

    pwkit calibrate data/cam.db3          # or an RGB-D folder; rewrites the camera file

Conventions: world = robot base, metres, seconds; extrinsics world-to-camera, OpenCV axes;
depth 0 = invalid, uint16 millimetres on disk. ``import pwkit.sense`` loads nothing heavy.
"""

from __future__ import annotations

from pwkit._lazy import lazy_getattr

_LAZY = {
    "RGBDFrame": "._frame",
    "CameraSource": "._frame",
    "DepthSource": "._frame",
    "stereo_depth_estimator": "._frame",
    "reproject_depth": "._frame",
    "SimCameraSource": "._sim",
    "RGBDFolderSource": "._folder",
    "write_rgbd_folder": "._folder",
    "RealSenseSource": "._realsense",
    "record_realsense": "._realsense",
    "import_realsense": "._realsense",
    "sidecar_paths": "._realsense",
    "CalibrationConfig": "._calibrate",
    "CalibrationResult": "._calibrate",
    "calibrate_camera": "._calibrate",
    "calibration_poses": "._calibrate",
    "save_calibration": "._calibrate",
    "sim_calibration_frames": "._calibrate",
    "ScenePoints": "._scene",
    "scene_points": "._scene",
    "model_observation": "._scene",
    "robot_pixels": "._scene",
    "WORKSPACE": "._scene",
    "VOXEL_M": "._scene",
    "MAX_SCENE_POINTS": "._scene",
    "read_camera_file": "._files",
    "write_camera_file": "._files",
    "read_frames_file": "._files",
    "write_frames_file": "._files",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = sorted(_LAZY)
