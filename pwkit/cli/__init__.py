"""The ``pwkit`` command line.

Each subcommand lives in its own module ``pwkit/cli/<name>.py`` that defines

    NAME: str                     the subcommand (``pwkit NAME ...``)
    HELP: str                     one line for ``pwkit --help``
    add_arguments(parser)         fills an ``argparse.ArgumentParser``
    run(args) -> int              does the work, returns the exit code

Modules are discovered here, so adding a subcommand touches no shared file. Entry points take
``argv: list[str] | None`` so tests run them in-process.

Errors: whatever a subcommand raises (a pwkit error, ``FileNotFoundError``, a bad safetensors
header, a size mismatch inside torch, ...) ends as one line ``pwkit CMD: error: ...`` on stderr
and exit code 1; ``pwkit --debug CMD ...`` (or ``--debug`` after CMD) prints the traceback too.
Ctrl-C prints ``pwkit CMD: error: interrupted`` and exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback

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
    parser.add_argument("--debug", action="store_true", help="on an error, print the full traceback too")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _commands().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="on an error, print the full traceback too")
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
    except KeyboardInterrupt:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"pwkit {args.command}: error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - every failure becomes one line and exit code 1
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"pwkit {args.command}: error: {describe_error(e)}", file=sys.stderr)
        return 1


def describe_error(exc: BaseException) -> str:
    """One line for an exception: a pwkit error's own message; any other exception's type and
    message (plus a hint that ``--debug`` shows the traceback)."""
    if isinstance(exc, PwkitError):
        text = str(exc)
    else:
        text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    text = " ".join(text.split())  # one line, whatever the message held
    if not isinstance(exc, PwkitError):
        text += " (run with --debug for the traceback)"
    return text


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
