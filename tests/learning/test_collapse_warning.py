"""`ttdrake learn`'s progress line tells a stuck run from a learning one: after the warm-up, a
warning when fewer than half of the last 10 balls were returned."""

from __future__ import annotations

from ttdrake.cli.learn import collapse_warning
from ttdrake.learning.loop import History


def _history(returned: list[bool]) -> History:
    hist = History()
    hist.goal_error = [2.1 if r is False else 0.01 for r in returned]
    hist.returned = list(returned)
    return hist


def test_warns_only_after_the_warm_up_and_below_half_returned():
    warmup = 30
    # the seed-106 lock-up: everything returned in the warm-up, nothing after it
    stuck = _history([True] * warmup + [False] * 10)
    assert "only 0% returned" in collapse_warning(stuck, warmup)
    assert collapse_warning(_history([True] * warmup + [False] * 9), warmup) == ""  # too early
    assert collapse_warning(_history([False] * 40), 40) == ""  # still in the warm-up
    half = _history([True] * warmup + [True, False] * 5)
    assert collapse_warning(half, warmup) == ""  # 50 % returned: no warning
    four = _history([True] * warmup + [True] * 4 + [False] * 6)
    assert "only 40% returned" in collapse_warning(four, warmup)
