"""``dsg env prepare``: fill the walkthrough map cache of a task ahead of training
(:func:`dsg_env.bench.prepare.prepare_maps`; the library docs say what an item is)."""

from __future__ import annotations

import argparse

from dsg_env.cli.args import key_values, output_dir, positive_int

__all__ = ["add_parser"]

_DESCRIPTION = """\
    dsg env prepare --task DSG/ObjectSearch-Kitchen-v0 --layouts 30 --workers 2 [--cache-dir DIR]
    dsg env prepare --task DSG/ObjectSearch-v0 --env random_layout=true --layouts 200 --executor ray

One work item per layout the task's episodes draw; each maps the layout's walkthrough into the cache
(a layout already there costs a load). Task ids are Gymnasium ids: the DSG/... ids of the `tasks`
package load through the dsg_env.envs entry-point group, or name the module (tasks:DSG/ObjectSearch-v0).
"""


def _load_task_plugins() -> None:
    """Register the ids of installed task packages (entry-point group ``dsg_env.envs``)."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="dsg_env.envs"):
        ep.load()()


def _task_id(value: str) -> str:
    """``type=`` of ``--task``: a registered Gymnasium id or ``module:id``."""
    from gymnasium.envs.registration import registry

    env_id = value
    if ":" in value:
        import importlib

        mod, _, env_id = value.partition(":")
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise argparse.ArgumentTypeError(f"cannot import {mod!r} for {value!r}: {e}") from None
    if env_id not in registry:
        _load_task_plugins()
    if env_id not in registry:
        known = sorted(k for k in registry if k.startswith("DSG/"))
        hint = f"registered: {', '.join(known)}" if known else "no DSG/ ids are registered: name the module (tasks:ID)"
        raise argparse.ArgumentTypeError(f"unknown task {env_id!r}; {hint}")
    return env_id


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("env", help="the embodied environment: prepare its walkthrough map cache")
    es = p.add_subparsers(dest="env_command", metavar="ENV_COMMAND")
    q = es.add_parser("prepare", help="precompute the walkthrough maps of a task's layouts",
                      description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("--task", required=True, type=_task_id, help="Gymnasium id, e.g. DSG/ObjectSearch-Kitchen-v0")
    q.add_argument("--layouts", type=positive_int, default=None,
                   help="how many layouts (default: every canonical layout of the task's room kinds)")
    q.add_argument("--workers", type=positive_int, default=None,
                   help="parallel layouts (processes, or Ray tasks); default: one single-threaded process per core")
    q.add_argument("--executor", default="local", choices=["local", "ray"])
    q.add_argument("--cache-dir", type=output_dir, default=None,
                   help="cache folder (default: $DSG_CACHE_DIR, else the user cache folder)")
    q.add_argument("--env", action="append", metavar="KEY=VALUE", help="env option, e.g. graph_source=dsg")
    q.set_defaults(func=_prepare)
    p.set_defaults(func=lambda a: p.print_help() or 0)


def _prepare(args) -> int:
    if args.executor == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ImportError("--executor ray needs Ray: pip install 'dsg-env[distributed]'")
    try:
        kwargs = key_values(args.env)
        import gymnasium as gym

        gym.make(args.task, **kwargs).close()  # an unknown option or bad value fails here, before any work
    except TypeError as e:
        raise ValueError(f"--env: {e}") from None
    from dsg_env.bench.prepare import prepare_maps

    res = prepare_maps(args.task, args.layouts, args.workers, args.executor, kwargs,
                       None if args.cache_dir is None else str(args.cache_dir))
    n = {s: sum(r.get("status") == s for r in res.done) for s in ("miss", "hit", "off")}
    print(f"{len(res.done)} layouts in {res.cache_dir}: {n['miss']} mapped, {n['hit']} already cached; "
          f"{len(res.errors)} failed; {res.wall_s:.1f} s")
    return 1 if res.errors else 0
