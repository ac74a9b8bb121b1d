"""``pwkit samples``: regenerate the sample data set (simulated DROID episodes + training clips).

Usage::

    pwkit samples --out data/samples --seed 0                # the committed default set
    pwkit samples --out /tmp/big --seed 1 --clips 400        # a bigger training set on demand
    pwkit samples --out /tmp/mix --clips 400 --skill-weights push=0.3,near_miss=0.3,grasp_lift=0.4
    pwkit samples --check data/samples                       # exit 0 iff the set matches its MANIFEST.json

A run writes into a temporary folder inside ``--out`` and swaps the finished ``droid/``, ``wds/``
(``h5/``) into place, ``MANIFEST.json`` last; it never deletes files it did not write (pass
``--force`` to replace folders whose content differs from their manifest).
"""

from __future__ import annotations

import argparse

NAME = "samples"
HELP = "regenerate sample data: simulated DROID episodes (droid/) and training clips (wds/)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from pwkit.sim import SKILL_WEIGHTS, SampleConfig

    d = SampleConfig()
    parser.add_argument("--out", default=None, help="output folder (droid/, wds/ and MANIFEST.json)")
    parser.add_argument("--check", default=None, metavar="DIR",
                        help="only check that DIR holds a finished sample set whose files match its "
                             "MANIFEST.json (exit 0) or say what differs (exit 1); writes nothing")
    parser.add_argument("--force", action="store_true",
                        help="replace droid/, wds/, h5/ in --out even when they hold files an earlier "
                             "run did not write (those files are deleted)")
    parser.add_argument("--seed", type=int, default=0, help="everything is drawn from this seed")
    parser.add_argument("--episodes", type=int, default=d.episodes, help=f"DROID-format episodes (default {d.episodes})")
    parser.add_argument("--clips", type=int, default=d.clips, help=f"training clips, train + test (default {d.clips})")
    parser.add_argument("--max-points", type=int, default=d.max_points,
                        help=f"ground-truth tracks per camera and clip (default {d.max_points})")
    parser.add_argument("--clips-per-scene", type=int, default=d.clips_per_scene,
                        help=f"at most this many clips per simulated scene (default {d.clips_per_scene})")
    parser.add_argument("--skill-weights", default=None, metavar="SKILL=W,...",
                        help="skill mix of the training clips, exactly these skills (default "
                             + ",".join(f"{k}={v}" for k, v in SKILL_WEIGHTS.items()) + ")")
    parser.add_argument("--h5", action="store_true", help="also write the clips as H5 files under h5/")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from pwkit.errors import ConfigError
    from pwkit.sim import SampleConfig, check_samples, generate_samples

    if (args.out is None) == (args.check is None):
        raise ConfigError("pass exactly one of --out DIR (generate) or --check DIR (verify)")
    if args.check is not None:
        problems = check_samples(args.check)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise ConfigError(f"--check {args.check}: {problems[0]}{more}; regenerate with pwkit samples --out")
        if not args.quiet:
            print(f"pwkit samples: {args.check} matches its MANIFEST.json")
        return 0
    if args.episodes < 0 or args.clips < 0:
        raise ConfigError(f"--episodes/--clips: expected >= 0, got {args.episodes}/{args.clips}")
    if args.clips_per_scene < 1:
        raise ConfigError(f"--clips-per-scene: expected >= 1, got {args.clips_per_scene}")
    if args.max_points < 1:
        raise ConfigError(f"--max-points: expected >= 1, got {args.max_points}")
    cfg = dataclasses.replace(SampleConfig(), episodes=args.episodes, clips=args.clips,
                              max_points=args.max_points, clips_per_scene=args.clips_per_scene,
                              h5=args.h5, skill_weights=_parse_weights(args.skill_weights))
    generate_samples(args.out, seed=args.seed, config=cfg, log=None if args.quiet else print, force=args.force)
    return 0


def _parse_weights(text: str | None) -> tuple[tuple[str, float], ...] | None:
    """``"push=0.3,near_miss=0.2"`` -> ``(("push", 0.3), ("near_miss", 0.2))`` (SampleConfig
    checks the names)."""
    from pwkit.cli._options import parse_name_values

    return None if text is None else tuple(parse_name_values(text, "--skill-weights"))
