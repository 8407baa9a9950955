"""The compute thread pools the map work runs on: torch's intra-op pool and numba's ``prange`` pool.

Both are OpenMP-style teams whose parallel regions end at a barrier: on a machine where other
processes want the same cores (the env workers of a vector env, a training process, a benchmark
beside it), a region waits for its descheduled thread. Measured on this project's 2-core machine with
a training run beside it (load 5-6), 300 live-``dsg`` env steps: 2.4-2.7 steps/s with the default
pools of 2 threads, 13.7 with 1 thread each (``DSGSourceConfig.threads``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["limited_threads", "set_threads", "thread_counts"]


def _numba():
    import numba

    from dsg_env.splat import _cpu  # noqa: F401  (numba's threading-layer priority, before the pool starts)

    return numba


def thread_counts() -> tuple[int, int]:
    """``(torch intra-op threads, numba threads)`` of the calling thread."""
    return torch.get_num_threads(), _numba().get_num_threads()


def set_threads(n: int) -> None:
    """Size both pools to ``n`` threads (numba's at most its ``NUMBA_NUM_THREADS``), process-wide for torch."""
    if int(n) < 1:
        raise ValueError(f"threads must be >= 1, got {n}")
    numba = _numba()
    torch.set_num_threads(int(n))
    numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))


@contextmanager
def limited_threads(n: int | None) -> Iterator[None]:
    """Run the block with both pools at ``n`` threads and restore the previous sizes after it
    (also on an exception); None leaves them as they are."""
    if n is None:
        yield
        return
    before = thread_counts()
    set_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        _numba().set_num_threads(before[1])
