"""The ``pwkit`` command line.

Each subcommand lives in its own module ``pwkit/cli/<name>.py`` that defines

    NAME: str                     the subcommand (``pwkit NAME ...``)
    HELP: str                     one line for ``pwkit --help``
    add_arguments(parser)         fills an ``argparse.ArgumentParser``
    run(args) -> int              does the work, returns the exit code

Modules are discovered here, so adding a subcommand touches no shared file. Entry points take
``argv: list[str] | None`` so tests run them in-process.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from pwkit.errors import PwkitError


def _commands() -> dict[str, object]:
    found = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            found[mod.NAME] = mod
    return found


def build_parser() -> argparse.ArgumentParser:
    from pwkit import __version__

    parser = argparse.ArgumentParser(prog="pwkit", description="PointWorld-style world models toolkit")
    parser.add_argument("--version", action="version", version=f"pwkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _commands().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except PwkitError as e:
        print(f"pwkit {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
