"""``dsg env prepare``: fill a walkthrough map cache ahead of training (:mod:`dsg_env.envs.map_cache`).

    dsg env prepare --task DSG/ObjectSearch-Kitchen-v0 --layouts 30 --workers 2 [--cache-dir DIR]
    dsg env prepare --task DSG/ObjectSearch-v0 --env random_layout=true --layouts 200 --executor ray

One work item per layout the task's episodes draw (:meth:`DynamicSceneEnv.layouts`): the env of the
task is made with its defaults and the ``--env`` overrides, and :meth:`DynamicSceneEnv.prepare_layout`
maps the layout's walkthrough into the cache (a layout already there costs a load). Items run in
``--workers`` processes or as Ray tasks (``--executor ray``, the executors of
:mod:`dsg_env.bench.runner`); a progress bar counts them, and a failed item is one line on stderr
(the others go on; the exit code is 1 then).

Task ids are Gymnasium ids. The ``DSG/...`` ids are registered by the ``tasks`` package, which
``dsg_env`` never imports: it is loaded through the ``dsg_env.envs`` entry-point group (declared in
``pyproject.toml``), or name its module in the id (``tasks:DSG/ObjectSearch-v0``).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

__all__ = ["PrepareResult", "prepare_maps"]


@dataclass
class PrepareResult:
    """What :func:`prepare_maps` did: per-layout status (``hit`` | ``miss`` | ``off``) and errors."""

    cache_dir: str
    done: list[dict] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def _make_env(task, env_kwargs: dict):
    """The unwrapped env of ``task`` (an id, ``module:id`` or an ``EnvSpec``: a spawned worker makes it
    from the spec's entry point without the registry of the parent)."""
    import gymnasium as gym

    return gym.make(task, **env_kwargs).unwrapped


def _prepare_one(args) -> dict:
    """Worker: map one layout's walkthrough into the cache; a failure is returned, not raised."""
    task, env_kwargs, scene, layout = args
    from dsg_env.bench.workers import worker_threads

    worker_threads()
    t0 = time.perf_counter()
    rec = {"scene": scene, "layout": layout}
    try:
        env = _make_env(task, env_kwargs)
        try:
            rec["status"] = env.prepare_layout(scene, layout)
        finally:
            env.close()
    except Exception as e:  # one line per failed layout; the others go on
        rec["error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"
    rec["seconds"] = time.perf_counter() - t0
    return rec


def prepare_maps(task: str, layouts: int | None = None, workers: int | None = None, executor: str = "local",
                 env_kwargs: dict | None = None, cache_dir: str | None = None, progress: bool = True,
                 log=None) -> PrepareResult:
    """Fill the walkthrough map cache for the first ``layouts`` layouts of ``task``.

    Args:
        task: a Gymnasium id (registered, or ``module:id``).
        layouts: how many layouts (None: every canonical one; required with ``random_layout``).
        workers: parallel processes (``local``) or Ray tasks (``ray``); None: one single-threaded process
            per usable core (:func:`dsg_env.bench.workers.default_workers`).
        executor: ``"local"`` or ``"ray"``.
        env_kwargs: overrides of the task env's defaults (``graph_source``, ``dsg``, ...).
        cache_dir: the cache folder (default: the env's, ``$DSG_CACHE_DIR`` or the user cache).
        progress: a tqdm bar on stderr.
        log: one-line messages (the errors), default stderr.

    Raises:
        ValueError: a source without a walkthrough map, no cache folder, or an executor not known.
    """
    from dsg_env.bench.workers import default_workers, process_pool, run_ray, usable_cores
    from dsg_env.envs.graph_sources import DSG_SOURCES

    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor {executor!r} (local | ray)")
    import gymnasium as gym

    kwargs = dict(env_kwargs or {})
    if cache_dir is not None:
        kwargs["cache_dir"] = str(cache_dir)
    spec = gym.spec(task)
    env = _make_env(spec, kwargs)
    try:
        c = env.config
        if c.graph_source not in DSG_SOURCES:
            raise ValueError(f"{task}: graph_source {c.graph_source!r} maps no walkthrough; nothing to prepare "
                             f"(one of {', '.join(DSG_SOURCES)} caches its maps)")
        if not c.cache_dir:
            raise ValueError("no cache folder: pass --cache-dir or set DSG_CACHE_DIR to a folder")
        items = env.layouts(layouts)
        kwargs["cache_dir"] = c.cache_dir  # workers use the folder this process resolved
    finally:
        env.close()
    say = log or (lambda s: print(s, file=sys.stderr))
    res = PrepareResult(cache_dir=str(kwargs["cache_dir"]))
    work = [(spec, kwargs, scene, layout) for scene, layout in items]
    if workers is None:
        workers = default_workers(len(work)) if executor == "local" else usable_cores()
    bar = None
    if progress and work:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(work), desc="walkthrough maps", unit="layout", disable=None, file=sys.stderr)
        say = log or (lambda s: tqdm.write(s, file=sys.stderr))

    def done(rec):
        if "error" in rec:
            res.errors.append(f"{rec['scene']} layout {rec['layout']}: {rec['error']}")
            say(f"dsg env prepare: error: {res.errors[-1]}")
        else:
            res.done.append(rec)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{rec['scene']} {rec.get('status', 'error')}")

    t0 = time.perf_counter()
    try:
        if executor == "ray":
            for rec in run_ray(work, workers, _prepare_one):
                done(rec)
        elif workers <= 1 or len(work) <= 1:
            for w in work:
                done(_prepare_one(w))
        else:
            from concurrent.futures import as_completed

            os.environ["DSG_BENCH_THREADS"] = str(max(1, usable_cores() // workers))
            with process_pool(workers) as pool:
                for fu in as_completed([pool.submit(_prepare_one, w) for w in work]):
                    done(fu.result())
    finally:
        if bar is not None:
            bar.close()
    res.wall_s = time.perf_counter() - t0
    return res
