"""``pwkit calibrate``: a camera's pose in the robot base from frames of the arm at known joints.

Usage::

    pwkit calibrate FOLDER                       # an RGB-D folder: camera.json holds the guess
    pwkit calibrate REC.db3 --frames 6           # a RealSense recording (REC.camera.json, REC.frames.json)
    pwkit calibrate REC.db3 --depth stereo       # depth from the infrared pair (SGBM)

The source's camera file (``camera.json`` / ``<recording>.camera.json``) holds the rough
starting guess (or ``--guess`` names another camera file); the frames file gives each frame's
joints. The result replaces ``T_cam_world`` in the camera file (``--out`` writes elsewhere),
with a ``calibration`` report, where the camera sources read it. Prints a JSON summary.
"""

from __future__ import annotations

import argparse

NAME = "calibrate"
HELP = "estimate a camera's pose in the robot base by aligning its depth of the arm to the robot surface"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="an RGB-D folder or a RealSense recording (.db3)")
    parser.add_argument(
        "--guess", default=None, help="camera file with the starting guess (default: the source's)"
    )
    parser.add_argument(
        "--out", default=None, help="camera file to write (default: the source's camera file)"
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=8,
        help="use this many frames, spread over the source (default 8)",
    )
    parser.add_argument("--depth", choices=["sensor", "stereo"], default="sensor",
                        help="RealSense: the sensor's depth or the infrared pair through SGBM")  # fmt: skip
    parser.add_argument(
        "--foundation-stereo", default=None, help="FoundationStereo checkpoint for --depth stereo"
    )
    parser.add_argument(
        "--icp", type=int, default=0, help="trimmed ICP steps before the depth alignment"
    )
    parser.add_argument("--iterations", type=int, default=300, help="depth-alignment steps")
    parser.add_argument("--dry-run", action="store_true", help="print the result, write nothing")


def _open(args):
    from pathlib import Path

    from pwkit.errors import ConfigError
    from pwkit.sense import RealSenseSource, RGBDFolderSource, read_camera_file, sidecar_paths

    src = Path(args.source)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such folder or recording")
    if src.is_dir():
        cam_file = src / "camera.json"
        guess = read_camera_file(args.guess or cam_file)["T_cam_world"]
        source = RGBDFolderSource(src)
    elif src.suffix == ".db3":
        cam_file = sidecar_paths(src)[0]
        guess = read_camera_file(args.guess or cam_file)["T_cam_world"]
        source = RealSenseSource(
            src, depth=args.depth, T_cam_world=guess, foundation_stereo=args.foundation_stereo
        )
    else:
        raise ConfigError(
            f"{src}: expected an RGB-D folder or a RealSense recording ending in .db3"
        )
    source.set_extrinsic(guess)
    return source, cam_file, guess


def run(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from pwkit.errors import ConfigError
    from pwkit.sense import CalibrationConfig, calibrate_camera, save_calibration

    if args.frames < 1:
        raise ConfigError(f"--frames: expected >= 1, got {args.frames!r}")
    source, cam_file, guess = _open(args)
    with source:
        frames = [f for f in source.frames() if f.joints is not None]
    if not frames:
        raise ConfigError(
            f"{args.source}: no frame has robot joints (the frames file needs 'joints')"
        )
    pick = np.unique(
        np.linspace(0, len(frames) - 1, min(args.frames, len(frames))).round().astype(int)
    )
    cfg = CalibrationConfig(icp_iterations=args.icp, iterations=args.iterations,
                            texture_threshold=4.0 if args.depth == "stereo" else None)  # fmt: skip
    res = calibrate_camera([frames[i] for i in pick], initial=guess, config=cfg)
    out = args.out or cam_file
    summary = {"source": str(args.source), "frames_used": [int(frames[i].index) for i in pick], **res.summary(),
               "T_cam_world": res.T_cam_world.tolist(), "written": None if args.dry_run else str(out)}  # fmt: skip
    if not args.dry_run:
        save_calibration(res, out)
    print(json.dumps(summary))
    return 0 if res.ok else 1
