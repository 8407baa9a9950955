"""The ``dsg`` command line. Each command group lives in its own module with ``add_parser(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# (module, command name). A module that does not exist yet is skipped; any other import error raises.
COMMANDS: list[str] = [
    "dsg_env.sim.commands",
    "dsg_env.data.commands",
    "dsg_env.run_commands",
    "dsg_env.bench.commands",
    "dsg_env.demo",
]


def build_parser() -> argparse.ArgumentParser:
    from dsg_env import __version__

    parser = argparse.ArgumentParser(prog="dsg", description="dsg-env: dynamic 3D scene graphs (DSG).")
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
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
