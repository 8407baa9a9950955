"""Running tasks on this machine's cores: thread pools, worker processes, Ray, and how many workers fit.

Shared by the benchmark runner (:mod:`dsg_env.bench.runner`) and the env map preparation
(:mod:`dsg_env.bench.prepare`).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

__all__ = ["WORKER_MEMORY_GB", "default_workers", "load_average", "process_pool", "run_ray", "ticks",
           "usable_cores", "worker_threads"]

_TICKS = None  # a worker process's queue for progress ticks (set by the pool initializer)


def ticks():
    """This worker process's progress queue (None outside a pool started with one)."""
    return _TICKS


def worker_threads() -> None:
    """In a parallel worker (``DSG_BENCH_THREADS`` set): one thread-pool size for torch and numba
    (:func:`dsg_env.splat.threads.set_threads`; it sets numba's threading-layer priority before the
    pool starts, so no worker prints numba's TBB version warning)."""
    if not os.environ.get("DSG_BENCH_THREADS"):
        return
    from dsg_env.splat.threads import set_threads

    set_threads(int(os.environ["DSG_BENCH_THREADS"]))


def _exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker initializer: a thread that ends the worker once its parent is gone (``kill -9`` included)."""
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)  # orphaned: nobody collects the result

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(parent_pid: int, queue=None) -> None:
    global _TICKS
    _TICKS = queue
    _exit_with_parent(parent_pid)


def process_pool(workers: int, queue=None) -> ProcessPoolExecutor:
    """Local worker processes that exit with this one; ``queue``: where they put progress ticks (:func:`ticks`)."""
    # spawn, not fork: forking a process whose OpenMP / torch thread pools are running can crash the child
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(os.getpid(), queue))


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, which containers and ``taskset`` narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS / Windows
        return os.cpu_count() or 1


#: Memory budget of one benchmark worker: the peak resident set of a ``dsg`` task at 160x120 was 0.95 GB
#: (FloorPlan318, ``/usr/bin/time -v``), doubled for larger scenes and resolutions.
WORKER_MEMORY_GB = 2.0


def default_workers(n_tasks: int) -> int:
    """Workers for ``n_tasks``: one single-threaded process per usable core, bounded by the tasks and the memory.

    Tasks are independent and a keyframe's kernels are small at 160x120, so processes scale better than
    one process's thread pools (which stall against any other load on the cores).
    """
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):  # pragma: no cover - no sysconf
        mem_gb = float("inf")
    return max(1, min(usable_cores(), n_tasks, int(mem_gb // WORKER_MEMORY_GB) or 1))


def load_average() -> float | None:
    """The 1-minute load average (None where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):  # pragma: no cover - Windows
        return None


def run_ray(tasks: Sequence[tuple], workers: int, fn: Callable):
    """Spread tasks over Ray (a running cluster from ``RAY_ADDRESS``, else a local instance); each
    task is ``fn(task)`` ."""
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the optional extra
        raise RuntimeError("executor='ray' needs Ray: pip install 'dsg-env[distributed]'") from e
    started = False
    if not ray.is_initialized():
        ray.init(address=os.environ.get("RAY_ADDRESS"), num_cpus=None if os.environ.get("RAY_ADDRESS") else workers,
                 include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()
