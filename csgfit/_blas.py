"""One BLAS thread for the small, many-times-repeated products of the detector and the CSG search."""
from __future__ import annotations

from contextlib import nullcontext

__all__ = ["single_threaded_blas"]


def single_threaded_blas():
    """A ``with`` context holding BLAS to one thread (threadpoolctl, when installed; else no-op).

    The RANSAC scoring ((H, 3) @ (3, M) with H ~ 200, M ~ 2000) and the search's matrix-vector products
    (tens of candidates x tens of thousands of samples) are too small or too memory-bound for a second
    thread to pay: on the 2-core benchmark machine with another job holding both cores, a 2-thread product
    waited on its partner thread for up to ~40x the single-thread time (0.17 ms against 8 ms for the search's
    sgemv; benchmarks/profile_pipeline.py). Thread count changes no bits of the K = 3 products; it does change
    the last float32 bits of long dot products (multi-threaded OpenBLAS gemv sums partial dot products), so
    with one thread those bits no longer depend on the machine's core count.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional, as in csgfit.api: without it BLAS keeps its own thread count
        return nullcontext()
    return threadpool_limits(1, user_api="blas")
