"""One way to limit threads: the BLAS / OpenMP pools (threadpoolctl) and torch's intra-op pool.

Every caller that wants a thread count — ``csgfit.fit_primitives(threads=...)``, the ``csgfit`` and ``regpn``
command lines, the regressor's chunked forward pass, the RANSAC scoring and CSG search loops — enters
:func:`thread_limit` (a script's ``main`` that wants one count for the whole run: :func:`hold_thread_limit`);
nothing else in the code sets a thread count, and no module keeps one in a global.
"""
from __future__ import annotations

import contextlib
from contextvars import ContextVar
from typing import Iterator

__all__ = ["thread_limit", "hold_thread_limit", "budget"]

_BUDGET: ContextVar[int] = ContextVar("regpn_thread_budget", default=1)


def budget() -> int:
    """The count of the innermost :func:`thread_limit` around the caller (1 outside any), for the calls that take a
    thread count as an argument (scipy's ``cKDTree.query(workers=...)``; their results do not depend on it)."""
    return _BUDGET.get()


@contextlib.contextmanager
def thread_limit(n: int | None, *, blas: bool = True, openmp: bool = True, torch: bool = True) -> Iterator[None]:
    """Hold the chosen pools to ``n`` threads inside the ``with`` block; the previous counts come back after.

    ``n=None`` changes nothing. ``blas`` / ``openmp`` are threadpoolctl's user APIs (no-op when threadpoolctl
    cannot find the library); ``torch`` is ``torch.set_num_threads`` (imports torch: a caller that never runs
    torch passes ``torch=False``). The counts are process-wide: other Python threads see them too.

    Why one thread is often the right count here: the detector's and the search's products are small and run
    many times, and a second thread that waits for a busy core costs far more than it saves (benchmarks/
    profile_pipeline.py shows it); a single thread also makes the last float32 bits of long
    dot products independent of the machine's core count.
    """
    if n is None:
        yield
        return
    n = int(n)
    if n < 1:
        raise ValueError(f"thread count must be >= 1, got {n}")
    with contextlib.ExitStack() as stack:
        stack.callback(_BUDGET.reset, _BUDGET.set(n))
        apis = [api for api, on in (("blas", blas), ("openmp", openmp)) if on]
        if apis:
            from threadpoolctl import threadpool_limits

            stack.enter_context(threadpool_limits(n, user_api=apis[0] if len(apis) == 1 else None))
        if torch:
            import torch as _torch

            prev = _torch.get_num_threads()
            if prev != n:
                _torch.set_num_threads(n)
                stack.callback(_torch.set_num_threads, prev)
        yield


def hold_thread_limit(n: int | None, *, blas: bool = True, openmp: bool = True, torch: bool = True) -> None:
    """:func:`thread_limit` entered now and held until the process ends (benchmark scripts' ``main``)."""
    _HELD.enter_context(thread_limit(n, blas=blas, openmp=openmp, torch=torch))


_HELD = contextlib.ExitStack()  # the limits hold_thread_limit entered; never closed
