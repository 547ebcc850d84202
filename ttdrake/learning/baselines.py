"""Stable-Baselines3 baselines on the one-step table-tennis environment (the paper's Fig. 5).

``train_baseline(method, episodes, hyperparams, seed)`` trains one SB3 method for ``episodes``
balls on ``TableTennisEnv`` and returns what every ball actually scored: the goal error and the
return flag of the action the environment executed, exploration noise included (the same
measurement the APRG loop records). One environment step is one episode, so the SB3 timestep
budget is the episode budget.

How the outcomes are recorded: ``OutcomeRecorder`` wraps the environment and appends
``info["goal_error"]``, ``info["returned"]``, ``info["hit"]`` and the action SB3 passed to
``step`` after every step. A callback (``StopAfterEpisodes``) stops learning after exactly
``episodes`` steps, because on-policy methods otherwise finish their last rollout.

Methods (``METHODS``):

| name | algorithm | notes |
|---|---|---|
| ddpg, td3, sac | SB3 off-policy | one-step episodes end in ``terminated``, so the critic's
target is the reward itself and gamma does not matter |
| ppo, a2c | SB3 on-policy | n_steps small, so that 200 episodes give several updates |
| trpo | sb3-contrib | |
| her | HerReplayBuffer on a goal-conditioned Dict view (``GoalDictEnv``) with DDPG, TD3 or SAC |

HER on a one-step problem: ``achieved_goal`` is the returned ball's landing point and
``desired_goal`` the goal (both scaled like the environment's goal). With one transition per
episode the ``future`` / ``final`` / ``episode`` strategies all relabel a transition with its own
landing point, so a virtual transition says "this stroke would have been perfect for a goal where
it landed", with the reward recomputed by the paper's formula (``compute_reward``, using the
stored ball height h). That is hindsight relabelling in its honest one-step form; no
information the other methods lack reaches the policy.

Random state: SB3 seeds Python's ``random``, NumPy's global generator and torch's global
generator through ``stable_baselines3.common.utils.set_random_seed`` when a model is built with
``seed=``; this module relies on that (SB3 draws its exploration noise from those generators) and
keeps no other global random state. The environment's ball draws come from ``env.reset(seed=)``,
which SB3 performs with the same seed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

try:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
except ImportError as exc:  # the [baselines] extra
    raise ImportError(
        "ttdrake.learning.baselines needs stable-baselines3, part of the baselines extra: "
        "pip install 'ttdrake[baselines]'"
    ) from exc

from ttdrake.learning.env import EnvConfig, TableTennisEnv
from ttdrake.learning.problem import GOAL_CENTRE, GOAL_SCALE
from ttdrake.learning.reward import HEIGHT_WEIGHT
from ttdrake.learning.tuned import BASELINE_METHODS

METHODS: tuple[str, ...] = BASELINE_METHODS
OFF_POLICY = ("ddpg", "td3", "sac")
ON_POLICY = ("ppo", "a2c", "trpo")
NET_ARCHS: dict[str, list[int]] = {"small": [64, 64], "medium": [128, 128], "large": [256, 256]}
PAPER_ENV = EnvConfig(scenario="serve", bounce="paper", noise="none")


@dataclass
class BaselineRun:
    """Per-episode outcomes of one training run (metres) and its wall time."""

    method: str
    seed: int
    goal_error: list[float] = field(default_factory=list)  # m, executed action's error
    returned: list[bool] = field(default_factory=list)  # landed on the opponent's half
    hit: list[bool] = field(default_factory=list)  # the blade met the ball
    action: list[list[float]] = field(default_factory=list)  # normalised action executed
    seconds: float = 0.0

    def last(self, k: int) -> dict[str, float]:
        """Mean goal error (m) and return rate over the last k episodes."""
        e = np.asarray(self.goal_error[-k:], dtype=float)
        return {
            "mean_goal_error": float(e.mean()) if e.size else float("nan"),
            "return_rate": float(np.mean(self.returned[-k:])) if e.size else float("nan"),
        }


class OutcomeRecorder(gym.Wrapper):
    """Appends each step's action and ``info`` outcome to ``self.run`` (see module docstring)."""

    def __init__(self, env: gym.Env, run: BaselineRun) -> None:
        super().__init__(env)
        self.run = run

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.run.goal_error.append(float(info["goal_error"]))
        self.run.returned.append(bool(info["returned"]))
        self.run.hit.append(bool(info["hit"]))
        self.run.action.append(np.asarray(action, dtype=float).reshape(-1).tolist())
        return obs, reward, terminated, truncated, info


class GoalDictEnv(gym.Wrapper):
    """Goal-conditioned view of the one-step environment for HerReplayBuffer.

    Observation: Dict(observation = scaled hitting state (9), achieved_goal = scaled landing point
    of the last stroke (zeros before the stroke), desired_goal = scaled goal (2)). Goals are
    scaled as in the environment's observation, ``(g - GOAL_CENTRE) / GOAL_SCALE``.
    ``info`` is reduced to what ``compute_reward`` and the recorder need, so that HER's copy of
    the info dicts stays cheap.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        goal = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "observation": gym.spaces.Box(-10.0, 10.0, (9,), np.float32),
                "achieved_goal": goal,
                "desired_goal": goal,
            }
        )

    def _dict(self, obs: np.ndarray, achieved: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "observation": obs[:9].astype(np.float32),
            "achieved_goal": np.asarray(achieved, dtype=np.float32),
            "desired_goal": obs[9:11].astype(np.float32),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._dict(obs, np.zeros(2)), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        landing = np.clip((info["landing"] - GOAL_CENTRE) / GOAL_SCALE, -10.0, 10.0)
        small = {
            "height": float(info["height"]),
            "goal_error": float(info["goal_error"]),
            "returned": bool(info["returned"]),
            "hit": bool(info["hit"]),
            "landing": np.asarray(info["landing"], dtype=float),
        }
        return self._dict(obs, landing), reward, terminated, truncated, small

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any
    ) -> np.ndarray:
        """The paper's reward -|g_d - g_a| - 0.07 h (metres) for scaled goals, batched.

        ``info``: one info dict or an array of them (HER passes the stored ones); h is taken
        from their ``height``. The landing point is unscaled from ``achieved_goal`` (it was
        clipped to the observation box, so a far miss keeps a large, bounded error).
        """
        a = np.asarray(achieved_goal, dtype=float) * GOAL_SCALE + GOAL_CENTRE
        d = np.asarray(desired_goal, dtype=float) * GOAL_SCALE + GOAL_CENTRE
        if isinstance(info, dict):
            h = np.asarray(info["height"], dtype=float)
        else:
            h = np.array([i["height"] for i in np.asarray(info).reshape(-1)], dtype=float)
            h = h.reshape(a.shape[:-1])
        return -np.linalg.norm(d - a, axis=-1) - HEIGHT_WEIGHT * h


class StopAfterEpisodes(BaseCallback):
    """Stops ``learn`` once ``episodes`` environment steps (= episodes) have been taken."""

    def __init__(self, episodes: int) -> None:
        super().__init__(verbose=0)
        self.episodes = episodes

    def _on_step(self) -> bool:
        return self.num_timesteps < self.episodes


def _policy_kwargs(hp: dict[str, Any], on_policy: bool) -> dict[str, Any]:
    arch = NET_ARCHS[hp.get("net_arch", "medium")]
    kwargs: dict[str, Any] = {"net_arch": list(arch)}
    if on_policy:
        kwargs["log_std_init"] = float(hp.get("log_std_init", -1.0))
        kwargs["net_arch"] = {"pi": list(arch), "vf": list(arch)}
    return kwargs


def _off_policy_kwargs(algo: str, hp: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments common to DDPG/TD3/SAC from a hyperparameter dict."""
    kw: dict[str, Any] = {
        "learning_rate": float(hp.get("learning_rate", 1e-3)),
        "batch_size": int(hp.get("batch_size", 64)),
        "learning_starts": int(hp.get("learning_starts", 30)),
        "train_freq": 1,
        "gradient_steps": int(hp.get("gradient_steps", 1)),
        "tau": float(hp.get("tau", 0.005)),
        "gamma": 0.99,  # irrelevant: every transition is terminal
        "buffer_size": 10_000,
    }
    if algo in ("ddpg", "td3"):
        kw["action_noise"] = NormalActionNoise(
            np.zeros(3), float(hp.get("noise_std", 0.1)) * np.ones(3)
        )
    if algo == "td3":
        kw["policy_delay"] = int(hp.get("policy_delay", 2))
        kw["target_policy_noise"] = float(hp.get("target_policy_noise", 0.2))
    if algo == "sac":
        ent = hp.get("ent_coef", "auto")
        kw["ent_coef"] = ent if isinstance(ent, str) else float(ent)
    return kw


def make_model(method: str, env: gym.Env, hyperparams: dict[str, Any], seed: int) -> BaseAlgorithm:
    """The SB3 model for ``method`` (one of METHODS) on ``env`` with ``hyperparams``.

    Missing hyperparameters take this module's defaults (written out in the code below), not
    SB3's, because SB3's defaults assume budgets of 10^5-10^6 steps.
    """
    from sb3_contrib import TRPO
    from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

    hp = dict(hyperparams)
    common: dict[str, Any] = {"seed": seed, "verbose": 0, "device": "cpu"}
    if method in OFF_POLICY:
        cls = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[method]
        return cls(
            "MlpPolicy",
            env,
            policy_kwargs=_policy_kwargs(hp, on_policy=False),
            **_off_policy_kwargs(method, hp),
            **common,
        )
    if method == "her":
        from stable_baselines3 import HerReplayBuffer

        algo = str(hp.get("her_algo", "td3"))
        cls = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[algo]
        return cls(
            "MultiInputPolicy",
            env,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={
                "n_sampled_goal": int(hp.get("n_sampled_goal", 4)),
                "goal_selection_strategy": "future",
                "copy_info_dict": True,
            },
            policy_kwargs=_policy_kwargs(hp, on_policy=False),
            **_off_policy_kwargs(algo, hp),
            **common,
        )
    pk = _policy_kwargs(hp, on_policy=True)
    n_steps = int(hp.get("n_steps", 16))
    if method == "ppo":
        return PPO(
            "MlpPolicy",
            env,
            learning_rate=float(hp.get("learning_rate", 3e-4)),
            n_steps=n_steps,
            batch_size=min(int(hp.get("batch_size", 16)), n_steps),
            n_epochs=int(hp.get("n_epochs", 10)),
            gamma=0.99,  # irrelevant: every transition is terminal
            clip_range=float(hp.get("clip_range", 0.2)),
            ent_coef=float(hp.get("ent_coef", 0.0)),
            policy_kwargs=pk,
            **common,
        )
    if method == "a2c":
        return A2C(
            "MlpPolicy",
            env,
            learning_rate=float(hp.get("learning_rate", 7e-4)),
            n_steps=n_steps,
            gamma=0.99,
            ent_coef=float(hp.get("ent_coef", 0.0)),
            normalize_advantage=bool(hp.get("normalize_advantage", False)),
            policy_kwargs=pk,
            **common,
        )
    if method == "trpo":
        return TRPO(
            "MlpPolicy",
            env,
            learning_rate=float(hp.get("learning_rate", 1e-3)),
            n_steps=n_steps,
            batch_size=min(int(hp.get("batch_size", 16)), n_steps),
            gamma=0.99,
            target_kl=float(hp.get("target_kl", 0.01)),
            n_critic_updates=int(hp.get("n_critic_updates", 10)),
            policy_kwargs=pk,
            **common,
        )
    raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")


def make_env(method: str, run: BaselineRun, env_config: EnvConfig = PAPER_ENV) -> gym.Env:
    """The recorded environment a method trains on (HER gets the goal-conditioned view)."""
    env: gym.Env = OutcomeRecorder(TableTennisEnv(env_config), run)
    if method == "her":
        env = GoalDictEnv(env)
    return env


def train_baseline(
    method: str,
    episodes: int,
    hyperparams: dict[str, Any],
    seed: int,
    env_config: EnvConfig = PAPER_ENV,
) -> BaselineRun:
    """Train ``method`` for ``episodes`` balls; the executed actions' outcomes, per episode.

    Uses one torch thread (the nets are tiny and the machines are shared).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    torch.set_num_threads(1)
    run = BaselineRun(method=method, seed=seed)
    env = make_env(method, run, env_config)
    t0 = time.perf_counter()
    model = make_model(method, env, hyperparams, seed)
    # Off-policy methods stop on their own at total_timesteps; the callback also stops
    # on-policy methods mid-rollout, so every method sees exactly ``episodes`` balls.
    model.learn(total_timesteps=episodes, callback=StopAfterEpisodes(episodes))
    run.seconds = time.perf_counter() - t0
    env.close()
    if len(run.goal_error) != episodes:
        raise RuntimeError(f"{method}: recorded {len(run.goal_error)} episodes, wanted {episodes}")
    return run
