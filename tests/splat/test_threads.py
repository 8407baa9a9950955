import pytest
import torch

from dsg_env.splat.threads import limited_threads, set_threads, thread_counts


def test_limited_threads_sizes_both_pools_and_restores_them():
    before = thread_counts()
    set_threads(2)
    two = thread_counts()
    try:
        with limited_threads(1):
            assert thread_counts() == (1, 1, 1)
        assert thread_counts() == two
        with pytest.raises(RuntimeError), limited_threads(1):
            raise RuntimeError("boom")
        assert thread_counts() == two  # restored on an exception too
        with limited_threads(None):
            assert thread_counts() == two
    finally:
        torch.set_num_threads(before[0])
        import numba
        from threadpoolctl import threadpool_limits

        numba.set_num_threads(before[1])
        threadpool_limits(limits=before[2], user_api="blas")


def test_set_threads_rejects_zero():
    with pytest.raises(ValueError, match="threads must be >= 1"):
        set_threads(0)
