"""A fit's time budget: the seconds a call to :func:`csgfit.fit_primitives` may take (``output.time_budget``).

:func:`fit_budget` opens the budget of a fit; the stages ask it, through :func:`current`, whether to go on:

- the assembly's tree search stops improving at the budget's end and returns the best tree it has
  (:meth:`Budget.expired`, checked between search steps);
- optional work after a tree exists (pruning trials of the tree check, design-intent snapping, the guard's
  reassembly) is skipped once it ran out;
- a poor fit's retries with other seeds start only while the budget still holds a whole try (:meth:`Budget.fits`,
  the first try's own seconds as the estimate).

A budget that does not run out changes nothing: every check asks the clock and nothing else, so the same input
and seed give the same tree.json whatever the budget, unless it runs out. When it does, the result is the best
checked tree so far (``metrics["time_budget"]`` says what was cut short) and depends on the machine's speed.

The stages stop ``reserve`` seconds before the end (:data:`RESERVE_FRAC` of the budget, at most
:data:`RESERVE_MAX` s) so that the checks of the kept tree and the metrics fit in the budget too.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Callable, Iterator

__all__ = ["Budget", "fit_budget", "current", "clock", "RESERVE_FRAC", "RESERVE_MAX"]

#: Share of the budget kept for the checks, metrics and fallbacks after the stages stop (on InverseCSG 140 seen
#: from above the tree check, the guard and the metrics took 4-5 s after its search stopped).
RESERVE_FRAC = 0.25
#: The most seconds kept for them.
RESERVE_MAX = 5.0


def clock() -> float:
    """The budget's clock (seconds): ``time.perf_counter``. The one place a budget reads time; tests replace it."""
    return time.perf_counter()


class Budget:
    """The seconds a fit may take, from its start.

    ``seconds``: the budget (None or 0: no limit); ``clock``: a function returning seconds (default :func:`clock`,
    looked up at every call so that it can be replaced). ``cut`` lists, in order and once each, what was cut short
    (``"assembly search"``, ``"retries"``, ...).
    """

    def __init__(self, seconds: float | None, clock_fn: Callable[[], float] | None = None) -> None:
        self.seconds = float(seconds) if seconds else None
        self._clock = clock_fn
        self.start = self.now()
        self.cut: list[str] = []

    def now(self) -> float:
        return (self._clock or clock)()

    @property
    def limited(self) -> bool:
        return self.seconds is not None

    def elapsed(self) -> float:
        return self.now() - self.start

    def left(self) -> float:
        """Seconds until the stages must stop (the budget less its reserve); inf without a limit."""
        if self.seconds is None:
            return float("inf")
        reserve = min(RESERVE_FRAC * self.seconds, RESERVE_MAX)
        return self.seconds - reserve - self.elapsed()

    def expired(self, what: str | None = None) -> bool:
        """Whether the stages must stop now; records ``what`` is cut short when so."""
        out = self.left() <= 0.0
        if out and what:
            self.note(what)
        return out

    def fits(self, seconds: float, what: str | None = None) -> bool:
        """Whether work estimated at ``seconds`` still fits in what is left; records ``what`` when not."""
        ok = seconds <= self.left()
        if not ok and what:
            self.note(what)
        return ok

    def note(self, what: str) -> None:
        if what not in self.cut:
            self.cut.append(what)

    def report(self) -> dict | None:
        """``{"seconds", "cut"}`` when the budget ran out (for ``metrics["time_budget"]``), else None."""
        if not self.cut:
            return None
        return {"seconds": self.seconds, "cut": list(self.cut)}

    def message(self) -> str | None:
        """One line for the user when the budget ran out, else None."""
        if not self.cut:
            return None
        return (f"the time budget of {self.seconds:g} s ran out: {', '.join(self.cut)} cut short; the best checked "
                f"tree so far is returned (a larger --time-budget / output.time_budget gives the full fit)")


_NONE = Budget(None)
_CURRENT: ContextVar[Budget] = ContextVar("csgfit_fit_budget", default=_NONE)


def current() -> Budget:
    """The budget of the fit running in this context (an unlimited one outside :func:`fit_budget`)."""
    return _CURRENT.get()


@contextmanager
def fit_budget(seconds: float | None) -> Iterator[Budget]:
    """Open a fit's budget of ``seconds`` (None or 0: no limit) for the enclosed code; yields it."""
    budget = Budget(seconds)
    token = _CURRENT.set(budget)
    try:
        yield budget
    finally:
        _CURRENT.reset(token)
