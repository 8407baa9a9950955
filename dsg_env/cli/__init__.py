"""The ``dsg`` command line, the top of the ``dsg_env`` stack (nothing in ``dsg_env`` imports it).

Each command group lives in its own module of this package with ``add_parser(subparsers)``. A group
module imports only the standard library and :mod:`dsg_env.cli.args` when it is imported; the layers
it drives (torch, open3d, the pipeline) are imported inside its command functions, and options that
need them (a method registry's names) are declared through ``add_parser(..., arguments=fn)``, run
when that command is parsed or its help is printed. So ``dsg --help`` and ``dsg --version`` import
no layer at all.
"""

from __future__ import annotations

import importlib
import os
import sys

from dsg_env.cli.args import ArgParser, say_error

__all__ = ["COMMANDS", "build_parser", "main"]

# The command groups, in the order ``dsg --help`` lists them: modules with ``add_parser(subparsers)``.
COMMANDS: list[str] = [
    "dsg_env.cli.sim",
    "dsg_env.cli.data",
    "dsg_env.cli.run",
    "dsg_env.cli.bench",
    "dsg_env.cli.env",
    "dsg_env.cli.demo",
]
# Command groups of the packages above dsg_env (agents) register through this entry-point group, so
# dsg_env never imports them; one is loaded only when its command (or the full command list) is needed.
ENTRY_POINT_GROUP = "dsg_env.commands"


def _command_of(argv: list[str]) -> str | None:
    """The command named on the line (the first word that is not an option; ``dsg`` has no valued options)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> ArgParser:
    """The ``dsg`` parser. ``argv`` (default ``sys.argv[1:]``) only decides whether the entry-point
    groups are loaded: not when it names a command of :data:`COMMANDS`, nor for ``--version``."""
    from dsg_env import __version__

    parser = ArgParser(prog="dsg", description="dsg-env: dynamic 3D scene graphs (DSG).")
    parser.add_argument("--version", action="version", version=f"dsg-env {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(name).add_parser(sub)
    argv = sys.argv[1:] if argv is None else argv
    command = _command_of(argv)
    if command not in sub.choices and not (command is None and "--version" in argv):
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``dsg`` command; returns its exit code.

    A user error (a bad option, unusable data, a file that cannot be written, a missing optional
    package) is one line on stderr and exit code 2, never a traceback; any other failure is one line
    and exit code 1. ``DSG_DEBUG=1`` re-raises, with the traceback.
    """
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help / --version exit 0; its errors printed one line already
        if e.code in (0, None):
            raise
        return 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    prog = " ".join(["dsg"] + [str(v) for k, v in vars(args).items() if k.endswith("command") and v])
    debug = os.environ.get("DSG_DEBUG", "") not in ("", "0")
    try:
        return int(args.func(args) or 0)
    except SystemExit as e:  # a command's ``raise SystemExit("message")``
        if debug or isinstance(e.code, int) or e.code is None:
            raise
        say_error(prog, e.code)
        return 2
    except KeyboardInterrupt:
        say_error(prog, "interrupted")
        return 130
    except (ValueError, OSError, ImportError) as e:  # bad input data, unwritable paths, missing extras
        if debug:
            raise
        say_error(prog, e)
        return 2
    except Exception as e:
        if debug:
            raise
        say_error(prog, f"{type(e).__name__}: {e} (an internal error: DSG_DEBUG=1 shows the traceback)")
        return 1
