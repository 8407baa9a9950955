"""The compute thread pools the map work runs on: torch's intra-op pool, numba's ``prange`` pool and
numpy's BLAS (OpenBLAS; through ``threadpoolctl``).

All are OpenMP-style teams whose parallel regions end at a barrier: on a machine where other
processes want the same cores (the env workers of a vector env, a training process, a benchmark
beside it), a region waits for its descheduled thread. Measured on this project's 2-core machine with
a training run beside it (load 5-6), 300 live-``dsg`` env steps: 2.4-2.7 steps/s with the default
pools of 2 threads, 13.7 with 1 thread each (``DSGSourceConfig.threads``). OpenBLAS does the same: the
association's mask IoU (``mapping.association.mask_iou_matrix``, 2-8 detections against 40-150 objects at
80x60) took 0.6-108 ms a call with OpenBLAS's 2 threads and 0.24-0.94 ms with 1, at load 5.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["limited_threads", "set_threads", "thread_counts"]

_BLAS = None  # the process's threadpoolctl controller (numpy's BLAS is loaded by then)


def _blas():
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController().select(user_api="blas")
    return _BLAS


def _numba():
    import numba

    from dsg_env.splat import _cpu  # noqa: F401  (numba's threading-layer priority, before the pool starts)

    return numba


def thread_counts() -> tuple[int, int, int]:
    """``(torch intra-op threads, numba threads, BLAS threads)`` of the calling thread (BLAS: the most of
    numpy's BLAS libraries, 0 without one)."""
    return (torch.get_num_threads(), _numba().get_num_threads(),
            max((int(i["num_threads"]) for i in _blas().info()), default=0))


def _size_pools(n: int) -> None:
    """torch's and numba's pools (numba's at most its ``NUMBA_NUM_THREADS``) to ``n`` threads."""
    if int(n) < 1:
        raise ValueError(f"threads must be >= 1, got {n}")
    numba = _numba()
    torch.set_num_threads(int(n))
    numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))


def set_threads(n: int) -> None:
    """Size the pools to ``n`` threads (numba's at most its ``NUMBA_NUM_THREADS``), process-wide for torch
    and BLAS."""
    _size_pools(n)
    _blas().limit(limits=int(n))


@contextmanager
def limited_threads(n: int | None) -> Iterator[None]:
    """Run the block with the pools at ``n`` threads and restore the previous sizes after it
    (also on an exception); None leaves them as they are."""
    if n is None:
        yield
        return
    before = torch.get_num_threads(), _numba().get_num_threads()
    _size_pools(n)
    try:
        with _blas().limit(limits=int(n)):  # (restores each BLAS library's own size on exit)
            yield
    finally:
        torch.set_num_threads(before[0])
        _numba().set_num_threads(before[1])
