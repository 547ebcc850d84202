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
    assert "recovering" not in collapse_warning(stuck, warmup)
    assert "recovering" in collapse_warning(stuck, warmup, recover=True)  # the agent's default
    assert collapse_warning(_history([True] * warmup + [False] * 9), warmup) == ""  # too early
    assert collapse_warning(_history([False] * 40), 40) == ""  # still in the warm-up
    half = _history([True] * warmup + [True, False] * 5)
    assert collapse_warning(half, warmup) == ""  # 50 % returned: no warning
    four = _history([True] * warmup + [True] * 4 + [False] * 6)
    assert "only 40% returned" in collapse_warning(four, warmup)


def test_the_episode_log_and_the_simulate_line_carry_the_signal(tmp_path):
    import json
    from types import SimpleNamespace

    from ttdrake.learning.aprg import AprgAgent, AprgConfig
    from ttdrake.learning.env import EnvConfig, make_problem
    from ttdrake.learning.loop import collapsed, run_learning
    from ttdrake.systems.simulate_run import progress_line

    assert collapsed([True] * 30 + [False] * 10, 30) and not collapsed([False] * 39, 30)
    # a run of 12 balls with a 1-ball warm-up: every log line says whether it had collapsed
    agent = AprgAgent(AprgConfig(seed=0, warmup=1, critic_steps=5, actor_steps=2))
    run_learning(make_problem(EnvConfig()), agent, 12, seed=5, run_dir=tmp_path)
    lines = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    flags = [r["returned"] for r in lines]
    assert [r["collapsed"] for r in lines] == [collapsed(flags[: i + 1], 1) for i in range(12)]
    ball = SimpleNamespace(returned=False, hit=True, goal_error=2.0, accepted=True)
    good = SimpleNamespace(returned=True, hit=True, goal_error=0.01, accepted=True)
    stuck = [good] * 5 + [ball] * 10
    assert "stuck or still learning" in progress_line(stuck, 20, 1.0, warmup=5)
    assert "recovering" in progress_line(stuck, 20, 1.0, warmup=5, recover=True)
    assert "stuck" not in progress_line(stuck, 20, 1.0)  # no warm-up given: no verdict
    assert "stuck" not in progress_line([good] * 15, 20, 1.0, warmup=5)
