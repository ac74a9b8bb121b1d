"""``pwkit annotate``: DROID raw episodes -> PointWorld clips (H5 or WebDataset) + report.json.

Usage::

    pwkit annotate data/samples/droid --out /tmp/annotated            # every episode below
    pwkit annotate EPISODE_DIR --out OUT --perturb-m 0.03 --perturb-deg 3
    pwkit annotate EPISODE_DIR --out OUT --calibration ~/zed/settings   # real DROID: SN<serial>.conf
    pwkit annotate 'runs/*/success/*/*' --out OUT --format wds --tracker lk
    pwkit annotate EP --out OUT --depth foundation_stereo --depth-checkpoint ckpt/23-51-11
    pwkit annotate /data/droid_raw --out OUT --workers 8 --shards OUT/wds   # a DROID tree, 8 processes
    pwkit annotate /data/droid_raw --out OUT --ray auto                     # on a running Ray cluster

A DROID tree (``LAB/success|failure/DATE/EPISODE``) is searched for every episode below it. A
re-run into the same ``--out`` skips what is done (``episodes/<uuid>.json`` says so) and redoes
only what a killed run left unfinished; ``report.json`` lists done, rejected and failed episodes
with their reasons. ``--shards DIR`` then writes every done episode's clips as WebDataset shards
in the released layout with the split manifest ``DIR/wds_manifest.json``.
"""

from __future__ import annotations

import argparse

NAME = "annotate"
HELP = "annotate DROID episodes into PointWorld 3D point-flow clips (depth, extrinsics, tracks, lifting)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "episodes", nargs="+", help="episode folders, folders holding episodes, or glob patterns"
    )
    parser.add_argument(
        "--out", required=True, help="output folder (<uuid>.h5, episodes/<uuid>.json, report.json)"
    )
    parser.add_argument(
        "--calibration",
        default=None,
        metavar="DIR",
        help="folder of ZED SN<serial>.conf files (an episode's own calibration/ folder wins)",
    )
    parser.add_argument(
        "--format", choices=["h5", "wds"], default="h5", help="clip output format (default h5)"
    )
    parser.add_argument(
        "--depth", choices=["sgbm", "foundation_stereo"], default="sgbm", help="stereo depth stage"
    )
    parser.add_argument(
        "--depth-checkpoint",
        default=None,
        help="FoundationStereo .pth (cfg.yaml beside) or run folder",
    )
    parser.add_argument(
        "--depth-repo", default=None, help="FoundationStereo checkout to import the model from"
    )
    parser.add_argument(
        "--extrinsics-init",
        choices=["metadata", "vggt"],
        default="metadata",
        help="initial extrinsics",
    )
    parser.add_argument("--vggt-weights", default=None, help="local VGGT model.pt")
    parser.add_argument("--no-refine", action="store_true", help="skip the robot-depth refinement")
    parser.add_argument(
        "--perturb-m",
        type=float,
        default=0.0,
        help="add this calibration error to the initial extrinsics, m",
    )
    parser.add_argument(
        "--perturb-deg", type=float, default=0.0, help="add this rotation error, degrees"
    )
    parser.add_argument(
        "--tracker", choices=["dis", "lk", "cotracker3"], default="dis", help="2D tracker"
    )
    parser.add_argument(
        "--tracker-checkpoint",
        default=None,
        help="CoTracker3 checkpoint (for --tracker cotracker3)",
    )
    parser.add_argument(
        "--grid-step", type=int, default=2, help="seed a track every this many pixels (default 2)"
    )
    parser.add_argument(
        "--work-width",
        type=int,
        default=640,
        help="working image width, height follows (default 640: DROID's 1280x720 halved)",
    )
    parser.add_argument(
        "--max-clips", type=int, default=None, help="at most this many clips per episode"
    )
    parser.add_argument(
        "--keep-all-clips", action="store_true", help="ignore the end-effector motion keep rules"
    )
    parser.add_argument(
        "--write-rejected",
        action="store_true",
        help="write clips of episodes whose refinement is rejected",
    )
    parser.add_argument(
        "--no-resume", action="store_true", help="redo episodes already annotated in --out"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="episodes annotated at once on local processes (or the CPUs of --ray local)",
    )
    parser.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run episodes as Ray tasks: 'local' starts a local instance of --workers CPUs, "
        "'auto' or host:port joins a running cluster (needs pip install 'pwkit[ray]')",
    )
    parser.add_argument(
        "--shards",
        default=None,
        metavar="DIR",
        help="after the batch, write every done episode's clips as WebDataset shards "
        "(released layout + wds_manifest.json) into DIR (needs --format h5)",
    )
    parser.add_argument(
        "--split-manifest",
        default=None,
        metavar="JSON",
        help="a released wds_manifest.v1 deciding the train/test split of --shards",
    )
    parser.add_argument(
        "--samples-per-shard", type=int, default=64, help="clips per shard of --shards (default 64)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars or summary")


def _expand(items: list[str]):
    import glob
    from pathlib import Path

    from pwkit.data.droid import find_droid_episodes
    from pwkit.errors import FormatError

    out = []
    for it in items:
        paths = (
            [Path(p) for p in sorted(glob.glob(it))] if any(c in it for c in "*?[") else [Path(it)]
        )
        if not paths:
            raise FormatError(f"{it!r}: the pattern matches nothing")
        for p in paths:
            if not p.exists():
                raise FormatError(f"{p}: no such episode folder")
            if list(p.glob("metadata_*.json")):
                out.append(p)
                continue
            found = find_droid_episodes(p)
            if not found:
                raise FormatError(f"{p}: holds no DROID episode (no metadata_<uuid>.json below it)")
            out += found
    seen, uniq = set(), []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            uniq.append(p)
    return uniq


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import math

    from pwkit.annotate import AnnotateConfig, ClipConfig, LiftConfig, annotate_batch
    from pwkit.errors import ConfigError

    if args.max_clips is not None and args.max_clips < 1:
        raise ConfigError(
            f"--max-clips: expected >= 1 (or leave it out for all clips), got {args.max_clips}"
        )
    for flag, v in (("--perturb-m", args.perturb_m), ("--perturb-deg", args.perturb_deg)):
        if not math.isfinite(v) or v < 0:
            raise ConfigError(f"{flag}: expected a finite value >= 0, got {v}")
    if args.work_width < 64:
        raise ConfigError(f"--work-width: expected >= 64, got {args.work_width}")
    if args.workers < 1:
        raise ConfigError(f"--workers: expected >= 1, got {args.workers}")
    if args.samples_per_shard < 1:
        raise ConfigError(f"--samples-per-shard: expected >= 1, got {args.samples_per_shard}")
    if args.shards is not None and args.format != "h5":
        raise ConfigError(
            "--shards: builds the shards from H5 output; use --format h5 (the default)"
        )
    if args.split_manifest is not None and args.shards is None:
        raise ConfigError("--split-manifest: only with --shards DIR")
    dirs = _expand(args.episodes)
    depth_opts = {}
    if args.depth == "foundation_stereo":
        if not args.depth_checkpoint:
            raise ConfigError("--depth foundation_stereo needs --depth-checkpoint")
        depth_opts = {"checkpoint": args.depth_checkpoint, "repo_dir": args.depth_repo}
    vggt_opts = {}
    if args.extrinsics_init == "vggt":
        if not args.vggt_weights:
            raise ConfigError("--extrinsics-init vggt needs --vggt-weights")
        vggt_opts = {"weights": args.vggt_weights}
    tr_opts = {}
    if args.tracker == "cotracker3":
        if not args.tracker_checkpoint:
            raise ConfigError("--tracker cotracker3 needs --tracker-checkpoint")
        tr_opts = {"checkpoint": args.tracker_checkpoint}
    if args.grid_step < 1:
        raise ConfigError(f"--grid-step: expected >= 1, got {args.grid_step}")
    cfg = AnnotateConfig(
        calibration=str(args.calibration) if args.calibration else None,
        work_width=args.work_width,
        depth=args.depth,
        depth_options=depth_opts,
        extrinsics_init=args.extrinsics_init,
        vggt_options=vggt_opts,
        refine_enabled=not args.no_refine,
        perturb_translation_m=args.perturb_m,
        perturb_rotation_deg=args.perturb_deg,
        tracker=args.tracker,
        tracker_options=tr_opts,
        max_clips=args.max_clips,
        clips=dataclasses.replace(ClipConfig(), keep_all=args.keep_all_clips),
        lift=dataclasses.replace(LiftConfig(), grid_step=args.grid_step),
        write_rejected=args.write_rejected,
    )
    rep = annotate_batch(
        dirs,
        args.out,
        config=cfg,
        resume=not args.no_resume,
        progress=not args.quiet,
        output_format=args.format,
        workers=args.workers,
        ray_address=args.ray,
    )
    s = rep["summary"]["this_batch"]
    if not args.quiet:
        total = rep["summary"]
        print(
            f"pwkit annotate: {s['episodes']} episodes ({s['done']} done, {s['rejected']} rejected, "
            f"{s['failed']} failed, {s['skipped']} skipped), {s['clips']} clips in {total['seconds']} s -> {args.out}"
            f" (report.json: {total['episodes']} episodes, {total['clips']} clips in all)"
        )
        for uuid, e in rep["episodes"].items():
            if e.get("status") == "failed":
                print(f"  {uuid}: FAILED {e.get('error')}")
    if args.shards is not None:
        from pwkit.annotate import write_annotated_shards

        m = write_annotated_shards(
            args.out,
            args.shards,
            manifest=args.split_manifest,
            samples_per_shard=args.samples_per_shard,
        )
        if not args.quiet:
            c = m["pwkit"]["clips"]
            print(
                f"pwkit annotate: shards of {len(m['pwkit']['episodes'])} episodes ({c.get('train', 0)} train, "
                f"{c.get('test', 0)} test clips) -> {args.shards}"
            )
    return 0 if s["failed"] == 0 else 1
