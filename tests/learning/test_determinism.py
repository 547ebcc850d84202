"""A learning run is a function of its seed: whatever the torch thread count, whatever ran before
the episode, and across a save and load of the agent."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from ttdrake.learning.aprg import ACT_STREAM, TRAIN_STREAM, AprgAgent, AprgConfig
from ttdrake.learning.determinism import EpisodeGenerators
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import play_episode, run_learning
from ttdrake.learning.problem import action_to_physical

# Ten balls, full-batch critic on 1..10 rows: on this project's machine MKL's products of 5 rows
# already round differently on 1 and 2 threads, so without the agent's one-thread arithmetic
# these two runs part after the fifth ball.
RUN = """
import sys, torch
torch.set_num_threads(int(sys.argv[1]))
from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import run_learning
config = AprgConfig(seed=5, critic_prior=True, warmup=3, critic_steps=10, actor_steps=5)
agent = AprgAgent(config)
run_learning(make_problem(EnvConfig()), agent, 10, 1005, run_dir=sys.argv[2])
torch.save(agent.state_dict(), sys.argv[2] + "/agent.pt")
assert torch.get_num_threads() == int(sys.argv[1])  # the caller's setting is left as it was
"""


def test_runs_on_one_and_two_torch_threads_log_the_same_balls(tmp_path):
    folders = [tmp_path / "t1", tmp_path / "t2"]
    procs = [
        subprocess.Popen([sys.executable, "-c", RUN, str(k), str(folder)], stderr=subprocess.PIPE)
        for k, folder in zip((1, 2), folders, strict=True)
    ]
    for proc in procs:
        assert proc.wait(timeout=300) == 0, proc.stderr.read().decode()
        proc.stderr.close()
    logs = [(folder / "episodes.jsonl").read_bytes() for folder in folders]
    assert logs[0].count(b"\n") == 10 and logs[0] == logs[1]
    a, b = (torch.load(folder / "agent.pt", weights_only=False) for folder in folders)
    for net in ("critic", "actor"):
        for name in a[net]:
            assert torch.equal(a[net][name], b[net][name]), (net, name)


def test_an_episode_draws_from_generators_seeded_by_seed_and_episode():
    gens = EpisodeGenerators(9)
    first = gens.get(4, ACT_STREAM).normal(size=3)
    np.testing.assert_array_equal(first, np.random.default_rng((9, 4, ACT_STREAM)).normal(size=3))
    # later calls in the episode continue the stream; another episode starts afresh
    second = gens.get(4, ACT_STREAM).normal(size=3)
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(
        gens.get(5, ACT_STREAM).normal(size=3), np.random.default_rng((9, 5, 0)).normal(size=3)
    )
    # The agent's warm-up action of its k-th episode depends on (seed, k) alone, not on what the
    # agent drew before: an agent that acted many times in episode 0 and one that did not.
    cfg = AprgConfig(seed=9, warmup=10)
    s = np.array([-0.2, 0.1, 0.25, -4.0, 0.2, 0.5, 0.0, 10.0, 0.0])
    g = np.array([2.0, 0.0])
    busy, idle = AprgAgent(cfg), AprgAgent(cfg)
    for _ in range(5):
        busy.act(s, g)
    for agent in (busy, idle):
        agent.observe(s, g, np.array([0.0, 0.5, 1.2]), np.array([2.1, 0.0, 0.2]))
    noise = np.random.default_rng((9, 1, ACT_STREAM)).normal(0.0, cfg.warmup_std, (1, 3))
    expected = action_to_physical(np.clip(np.asarray(cfg.warmup_action) + noise, -1.0, 1.0))[0]
    np.testing.assert_array_equal(busy.act(s, g), expected)
    np.testing.assert_array_equal(idle.act(s, g), expected)
    # training draws its minibatches from the episode's other stream
    gens.get(0, TRAIN_STREAM)
    assert set(gens.state_dict()["streams"]) == {TRAIN_STREAM}


def test_an_agent_restored_from_its_state_continues_bit_for_bit(tmp_path):
    """Mid-run (after the warm-up, minibatches drawn from a buffer larger than the batch) the
    state_dict round trip, through a file, continues with the same balls and weights."""
    problem = make_problem(EnvConfig(scenario="serve"))
    cfg = AprgConfig(seed=2, warmup=4, critic_steps=6, actor_steps=3, batch_size=5)
    agent = AprgAgent(cfg)
    run_learning(problem, agent, 8, 3)
    torch.save(agent.state_dict(), tmp_path / "state.pt")
    copy = AprgAgent.from_state_dict(torch.load(tmp_path / "state.pt", weights_only=False))
    a = [play_episode(problem, agent, 3, i) for i in range(8, 12)]
    b = [play_episode(problem, copy, 3, i) for i in range(8, 12)]
    assert a == b
    for name, value in agent.critic.state_dict().items():
        assert torch.equal(value, copy.critic.state_dict()[name])
    for name, value in agent.actor.state_dict().items():
        assert torch.equal(value, copy.actor.state_dict()[name])
    with pytest.raises(ValueError, match="another config"):
        AprgAgent(AprgConfig(seed=3)).load_state_dict(agent.state_dict())


def test_a_state_dict_is_a_snapshot_that_later_training_leaves_alone():
    """Two agents restored from one in-memory state_dict, the first trained on before the second
    is made, play the same balls: torch's optimisers adopt the moment tensors they load and
    update them in place, so a state_dict that handed out live tensors changed under the first
    one's training (two restores then parted, found while testing the recovery)."""
    problem = make_problem(EnvConfig(scenario="serve"))
    agent = AprgAgent(AprgConfig(seed=2, warmup=4, critic_steps=6, actor_steps=3))
    run_learning(problem, agent, 6, 3)
    state = agent.state_dict()
    first = AprgAgent.from_state_dict(state)
    a = [play_episode(problem, first, 3, i) for i in range(6, 9)]
    run_learning(problem, agent, 9, 4)  # the original trains on too
    second = AprgAgent.from_state_dict(state)
    assert [play_episode(problem, second, 3, i) for i in range(6, 9)] == a
