"""The ``dsg`` command line. Each command group lives in its own module with ``add_parser(subparsers)``."""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

from dsg_env.cli_args import ArgParser, say_error

# (module, command name). A module that does not exist yet is skipped; any other import error raises.
COMMANDS: list[str] = [
    "dsg_env.sim.commands",
    "dsg_env.data.commands",
    "dsg_env.run_commands",
    "dsg_env.bench.commands",
    "dsg_env.bench.prepare",
    "dsg_env.demo",
]


def build_parser() -> ArgParser:
    from dsg_env import __version__

    parser = ArgParser(prog="dsg", description="dsg-env: dynamic 3D scene graphs (DSG).")
    parser.add_argument("--version", action="version", version=f"dsg-env {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).add_parser(sub)
    # Command groups of the packages above dsg_env (agents) register through an entry-point group,
    # so dsg_env never imports them.
    from importlib.metadata import entry_points

    for ep in entry_points(group="dsg_env.commands"):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``dsg`` command; returns its exit code.

    A user error (a bad option, unusable data, a file that cannot be written, a missing optional
    package) is one line on stderr and exit code 2, never a traceback; any other failure is one line
    and exit code 1. ``DSG_DEBUG=1`` re-raises, with the traceback.
    """
    parser = build_parser()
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


if __name__ == "__main__":
    sys.exit(main())
