"""Optuna tuning of every method (APRG, PRG and the SB3 baselines) and the tuned configurations.

Objective (the same for every method): train for ``EPISODES`` = 200 balls on the paper-faithful
simulation ``EnvConfig(scenario="serve", bounce="paper", noise="none")`` and take the mean goal
error (m) of the executed actions over episodes 151-200 (``LAST`` = 50; exploration included);
a configuration's score is the mean of that over the five ``TUNING_SEEDS`` (0-4). Evaluation
(benchmarks/sim_comparison.py) uses the disjoint ``EVAL_SEEDS`` (100-104). Each seed's value is
kept in the trial's user attributes and reported as an intermediate value (the running mean after
each seed). With ``prune=True`` a trial whose running mean after a seed is worse than the median of
earlier trials' at the same seed (``optuna.pruners.MedianPruner``, after 2 complete trials) stops
there as PRUNED; it is never chosen. A COMPLETE trial is always a full five-seed score. A run
that diverges (NaN in a network) raises, and benchmarks/tune.py records that trial as failed and
goes on.

Search spaces (``suggest``; "log" = log-uniform):

| method | parameter | range |
|---|---|---|
| aprg, prg | hidden | {32, 64, 128, 256} |
| | layers | 1-3 |
| | critic_lr, actor_lr | log [3e-4, 1e-2], log [1e-4, 1e-2] |
| | weight_decay | log [1e-7, 1e-3] |
| | critic_steps, actor_steps | log-int [10, 150], log-int [5, 100] (cost grows with both) |
| | warmup_action (alpha, beta, speed; normalised) | [-0.3, 0.3], [-0.2, 1.0], [-0.6, 0.8] |
| | warmup_std, explore_std | [0.05, 0.6], [0, 0.15] |
| | post_opt_steps, post_opt_lr (aprg only) | int [5, 60], log [0.005, 0.2]; prg: 0 |
| | post_opt_radius (aprg only; normalised) | log [0.02, 2] (2: unconstrained; added at trial 35) |
| | goal_jitter (m) | [0, 0.3] |
| ddpg, td3, sac, her | learning_rate | log [1e-4, 1e-2] |
| | batch_size | {32, 64, 128, 256} |
| | learning_starts | int [10, 60] |
| | gradient_steps | {1, 2, 4} |
| | tau | log [0.005, 0.2] |
| | net_arch | small 64x64, medium 128x128, large 256x256 |
| ddpg, td3, her | noise_std (Gaussian action noise, normalised) | [0.02, 0.5] |
| td3 | policy_delay, target_policy_noise | {1, 2}, [0, 0.3] |
| sac | ent_coef | log [1e-4, 0.2] |
| her | her_algo, n_sampled_goal (+ the sac/td3 ones) | {ddpg, td3, sac}, int [1, 8] |
| ppo | learning_rate, n_steps | log [1e-4, 1e-2], {8, 16, 32, 64} |
| | batch_size, n_epochs | {8, 16, 32, 64} (at most n_steps), int [1, 20] |
| | clip_range, ent_coef, log_std_init, net_arch | [0.1, 0.4], [0, 0.01], [-2.5, 0], as above |
| a2c | learning_rate, n_steps, ent_coef | log [1e-4, 1e-2], {2, 4, 8, 16}, [0, 0.01] |
| | normalize_advantage, log_std_init, net_arch | bool, [-2.5, 0], as above |
| trpo | learning_rate, n_steps, batch_size | log [1e-4, 1e-2], {16, 32, 64}, {8, 16, 32} |
| | target_kl, n_critic_updates | log [0.003, 0.1], int [5, 25] |
| | log_std_init, net_arch | [-2.5, 0], as above |

Not searched, for APRG / PRG: warmup = 30 episodes and batch_size = 256 (AprgConfig's), and the
paper's single critic without the model prior (ensemble = 1, critic_prior = False): an ensemble
multiplies the cost of a trial, and the prior is not the paper's method.

An empty study first evaluates the method's defaults (``AprgConfig``'s, or the defaults written in
``ttdrake.learning.baselines.make_model``), so a study never ends worse than them.

The chosen hyperparameters live in ``ttdrake/learning/tuned/<method>.json`` with the settings of
the study that produced them (``save_tuned``); ``tuned_config(method)`` reads them back.
"""

from __future__ import annotations

import datetime
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

try:
    import optuna
except ImportError as exc:  # the [baselines] extra
    raise ImportError(
        "ttdrake.learning.tuning needs optuna, part of the baselines extra: "
        "pip install 'ttdrake[baselines]' (the tuned values themselves are read by "
        "ttdrake.learning.tuned, which needs none)"
    ) from exc

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.learning.baselines import PAPER_ENV, train_baseline
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.learning.loop import run_learning
from ttdrake.learning.tuned import (  # noqa: F401  (re-exported: the tuning API in one place)
    METHODS,
    TUNED_DIR,
    aprg_config,
    tuned_config,
    tuned_record,
)

EPISODES = 200  # episodes per run
LAST = 50  # the score is the mean over the last LAST episodes (151-200)
TUNING_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
EVAL_SEEDS: tuple[int, ...] = (100, 101, 102, 103, 104)
DEFAULT_STORAGE = "sqlite:///benchmarks/results/optuna.db"
OBJECTIVE_TEXT = (
    "mean over seeds of the mean goal error (m) of the executed actions over episodes "
    "151-200 of a 200-episode run on EnvConfig(scenario='serve', bounce='paper', noise='none')"
)


@dataclass
class MethodRun:
    """Per-episode outcomes of one run of any method (metres)."""

    method: str
    seed: int
    goal_error: list[float] = field(default_factory=list)
    returned: list[bool] = field(default_factory=list)
    seconds: float = 0.0

    def score(self, last: int = LAST) -> float:
        """Mean goal error (m) over the last ``last`` episodes."""
        return float(np.mean(self.goal_error[-last:]))

    def return_rate(self, last: int = LAST) -> float:
        """Fraction of the last ``last`` balls returned to the opponent's half."""
        return float(np.mean(self.returned[-last:]))


def default_study_name(method: str) -> str:
    """The study name benchmarks/tune.py uses when none is given."""
    return f"ttdrake-{method}-serve-paper-{EPISODES}ep"


# ---- running a method --------------------------------------------------------------------------
def run_method(
    method: str,
    hyperparams: dict[str, Any],
    seed: int,
    episodes: int = EPISODES,
    env_config: EnvConfig = PAPER_ENV,
) -> MethodRun:
    """Train ``method`` for ``episodes`` balls with ``seed``; the executed actions' outcomes.

    APRG / PRG run ``ttdrake.learning.loop.run_learning`` (agent seed = environment seed =
    ``seed``); the SB3 methods run ``ttdrake.learning.baselines.train_baseline``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if method in ("aprg", "prg"):
        agent = AprgAgent(aprg_config(method, hyperparams, seed))
        hist = run_learning(make_problem(env_config), agent, episodes, seed)
        return MethodRun(
            method, seed, list(hist.goal_error), list(hist.returned), time.perf_counter() - t0
        )
    run = train_baseline(method, episodes, hyperparams, seed, env_config)
    return MethodRun(method, seed, list(run.goal_error), list(run.returned), run.seconds)


# ---- search spaces -----------------------------------------------------------------------------
def _suggest_aprg(trial: optuna.Trial, method: str) -> dict[str, Any]:
    hp: dict[str, Any] = {
        "hidden": trial.suggest_categorical("hidden", [32, 64, 128, 256]),
        "layers": trial.suggest_int("layers", 1, 3),
        "critic_lr": trial.suggest_float("critic_lr", 3e-4, 1e-2, log=True),
        "actor_lr": trial.suggest_float("actor_lr", 1e-4, 1e-2, log=True),
        "weight_decay": trial.suggest_float("weight_decay", 1e-7, 1e-3, log=True),
        "critic_steps": trial.suggest_int("critic_steps", 10, 150, log=True),
        "actor_steps": trial.suggest_int("actor_steps", 5, 100, log=True),
        "warmup_action": [
            trial.suggest_float("warmup_alpha", -0.3, 0.3),
            trial.suggest_float("warmup_beta", -0.2, 1.0),
            trial.suggest_float("warmup_speed", -0.6, 0.8),
        ],
        "warmup_std": trial.suggest_float("warmup_std", 0.05, 0.6),
        "explore_std": trial.suggest_float("explore_std", 0.0, 0.15),
        "goal_jitter": trial.suggest_float("goal_jitter", 0.0, 0.3),
    }
    if method == "aprg":
        hp["post_opt_steps"] = trial.suggest_int("post_opt_steps", 5, 60)
        hp["post_opt_lr"] = trial.suggest_float("post_opt_lr", 0.005, 0.2, log=True)
        hp["post_opt_radius"] = trial.suggest_float("post_opt_radius", 0.02, 2.0, log=True)
    else:
        hp["post_opt_steps"] = 0
    return hp


def _suggest_off_policy(trial: optuna.Trial, algo: str) -> dict[str, Any]:
    hp: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-2, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [32, 64, 128, 256]),
        "learning_starts": trial.suggest_int("learning_starts", 10, 60),
        "gradient_steps": trial.suggest_categorical("gradient_steps", [1, 2, 4]),
        "tau": trial.suggest_float("tau", 0.005, 0.2, log=True),
        "net_arch": trial.suggest_categorical("net_arch", ["small", "medium", "large"]),
    }
    if algo in ("ddpg", "td3"):
        hp["noise_std"] = trial.suggest_float("noise_std", 0.02, 0.5)
    if algo == "td3":
        hp["policy_delay"] = trial.suggest_categorical("policy_delay", [1, 2])
        hp["target_policy_noise"] = trial.suggest_float("target_policy_noise", 0.0, 0.3)
    if algo == "sac":
        hp["ent_coef"] = trial.suggest_float("ent_coef", 1e-4, 0.2, log=True)
    return hp


def _suggest_on_policy_common(trial: optuna.Trial) -> dict[str, Any]:
    return {
        "log_std_init": trial.suggest_float("log_std_init", -2.5, 0.0),
        "net_arch": trial.suggest_categorical("net_arch", ["small", "medium", "large"]),
    }


def suggest(trial: optuna.Trial, method: str) -> dict[str, Any]:
    """Hyperparameters for ``method`` drawn from its search space (module docstring)."""
    if method in ("aprg", "prg"):
        return _suggest_aprg(trial, method)
    if method in ("ddpg", "td3", "sac"):
        return _suggest_off_policy(trial, method)
    if method == "her":
        algo = trial.suggest_categorical("her_algo", ["ddpg", "td3", "sac"])
        hp = _suggest_off_policy(trial, algo)
        hp["her_algo"] = algo
        hp["n_sampled_goal"] = trial.suggest_int("n_sampled_goal", 1, 8)
        return hp
    lr = trial.suggest_float("learning_rate", 1e-4, 1e-2, log=True)
    if method == "ppo":
        return {
            "learning_rate": lr,
            "n_steps": trial.suggest_categorical("n_steps", [8, 16, 32, 64]),
            "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32, 64]),
            "n_epochs": trial.suggest_int("n_epochs", 1, 20),
            "clip_range": trial.suggest_float("clip_range", 0.1, 0.4),
            "ent_coef": trial.suggest_float("ent_coef", 0.0, 0.01),
            **_suggest_on_policy_common(trial),
        }
    if method == "a2c":
        return {
            "learning_rate": lr,
            "n_steps": trial.suggest_categorical("n_steps", [2, 4, 8, 16]),
            "ent_coef": trial.suggest_float("ent_coef", 0.0, 0.01),
            "normalize_advantage": trial.suggest_categorical("normalize_advantage", [False, True]),
            **_suggest_on_policy_common(trial),
        }
    if method == "trpo":
        return {
            "learning_rate": lr,
            "n_steps": trial.suggest_categorical("n_steps", [16, 32, 64]),
            "batch_size": trial.suggest_categorical("batch_size", [8, 16, 32]),
            "target_kl": trial.suggest_float("target_kl", 0.003, 0.1, log=True),
            "n_critic_updates": trial.suggest_int("n_critic_updates", 5, 25),
            **_suggest_on_policy_common(trial),
        }
    raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")


def default_params(method: str) -> dict[str, Any]:
    """Optuna parameters (search-space names) of the method's defaults, enqueued first."""
    if method in ("aprg", "prg"):
        c = AprgConfig()
        p: dict[str, Any] = {
            "hidden": c.hidden,
            "layers": c.layers,
            "critic_lr": c.critic_lr,
            "actor_lr": c.actor_lr,
            "weight_decay": c.weight_decay,
            "critic_steps": min(c.critic_steps, 150),
            "actor_steps": min(c.actor_steps, 100),
            "warmup_alpha": c.warmup_action[0],
            "warmup_beta": c.warmup_action[1],
            "warmup_speed": c.warmup_action[2],
            "warmup_std": c.warmup_std,
            "explore_std": c.explore_std,
            "goal_jitter": c.goal_jitter,
        }
        if method == "aprg":
            p |= {
                "post_opt_steps": c.post_opt_steps,
                "post_opt_lr": c.post_opt_lr,
                "post_opt_radius": c.post_opt_radius,
            }
        return p
    off = {
        "learning_rate": 1e-3,
        "batch_size": 64,
        "learning_starts": 30,
        "gradient_steps": 1,
        "tau": 0.005,
        "net_arch": "medium",
    }
    table: dict[str, dict[str, Any]] = {
        "ddpg": off | {"noise_std": 0.1},
        "td3": off | {"noise_std": 0.1, "policy_delay": 2, "target_policy_noise": 0.2},
        "sac": off | {"ent_coef": 0.01},
        "her": off | {"her_algo": "td3", "noise_std": 0.1, "policy_delay": 2,
                      "target_policy_noise": 0.2, "n_sampled_goal": 4},
        "ppo": {"learning_rate": 3e-4, "n_steps": 16, "batch_size": 16, "n_epochs": 10,
                "clip_range": 0.2, "ent_coef": 0.0, "log_std_init": -1.0, "net_arch": "medium"},
        "a2c": {"learning_rate": 7e-4, "n_steps": 16, "ent_coef": 0.0,
                "normalize_advantage": False, "log_std_init": -1.0, "net_arch": "medium"},
        "trpo": {"learning_rate": 1e-3, "n_steps": 16, "batch_size": 16, "target_kl": 0.01,
                 "n_critic_updates": 10, "log_std_init": -1.0, "net_arch": "medium"},
    }  # fmt: skip
    return dict(table[method])


def params_to_hyperparams(method: str, params: dict[str, Any]) -> dict[str, Any]:
    """Turn a trial's Optuna parameters into the method's hyperparameter dict (run_method's).

    A parameter the trial does not have (added to the search space after it ran) takes the
    method's default, which is what that trial ran with."""
    trial = optuna.trial.FixedTrial(default_params(method) | dict(params))
    return suggest(trial, method)


# ---- the objective and the study ---------------------------------------------------------------
def make_objective(
    method: str,
    seeds: tuple[int, ...] = TUNING_SEEDS,
    episodes: int = EPISODES,
    last: int = LAST,
    env_config: EnvConfig = PAPER_ENV,
    log: Callable[[str], None] | None = None,
    prune: bool = False,
) -> Callable[[optuna.Trial], float]:
    """The Optuna objective of ``method``: mean over ``seeds`` of each run's last-``last`` error.

    Per-seed scores (m), return rates and seconds are stored as the trial's user attributes.
    ``prune``: ask the study's pruner after each seed (module docstring).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")

    def objective(trial: optuna.Trial) -> float:
        hp = suggest(trial, method)
        scores: list[float] = []
        rates: list[float] = []
        seconds: list[float] = []
        for i, seed in enumerate(seeds):
            run = run_method(method, hp, seed, episodes, env_config)
            scores.append(run.score(last))
            rates.append(run.return_rate(last))
            seconds.append(run.seconds)
            trial.report(float(np.mean(scores)), i)
            trial.set_user_attr("per_seed", scores)
            if prune and i + 1 < len(seeds) and trial.should_prune():
                if log is not None:
                    log(f"{method} trial {trial.number}: pruned after {i + 1} seed(s), "
                        f"{1000 * np.mean(scores):.1f} mm")  # fmt: skip
                raise optuna.TrialPruned()
        trial.set_user_attr("seeds", list(seeds))
        trial.set_user_attr("per_seed", scores)
        trial.set_user_attr("return_rate", float(np.mean(rates)))
        trial.set_user_attr("seconds", float(np.sum(seconds)))
        value = float(np.mean(scores))
        if log is not None:
            log(
                f"{method} trial {trial.number}: {1000 * value:.1f} mm, return "
                f"{np.mean(rates):.2f}, {np.sum(seconds):.0f} s, {trial.params}"
            )
        return value

    return objective


HEARTBEAT_INTERVAL = 60  # s between a running trial's heartbeats in a database storage
GRACE_PERIOD = 180  # s without a heartbeat after which a running trial is failed
MAX_RETRY = 2  # re-runs of a trial whose worker died (server databases; a third death ends it)


def open_storage(
    storage: str,
    heartbeat_interval: int = HEARTBEAT_INTERVAL,
    grace_period: int = GRACE_PERIOD,
    max_retry: int | None = MAX_RETRY,
) -> optuna.storages.BaseStorage | str:
    """The Optuna storage for a URL; SQLite gets a long lock timeout for several workers.

    Database storages get a heartbeat: the trial of a killed worker is marked FAIL once
    ``grace_period`` (s) passes without one, by the next worker that starts a trial, instead of
    staying RUNNING. A server database (PostgreSQL, MySQL: several machines share the study)
    also re-queues that trial, with the same parameters, for any worker to run, at most
    ``max_retry`` times (``None``: always); the retry names the original in its system attributes
    (``optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number``). SQLite keeps
    today's behaviour: the dead trial is failed and not retried.
    """
    if storage.startswith("sqlite:"):
        path = storage.removeprefix("sqlite:///")
        if path and not path.startswith(":memory:"):
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.RDBStorage(
            storage,
            engine_kwargs={"connect_args": {"timeout": 120}},
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
        )
    if "://" in storage:
        return optuna.storages.RDBStorage(
            storage,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                max_retry=max_retry
            ),
        )
    return storage


PRUNER_TEXT = "MedianPruner(n_startup_trials=2, n_warmup_steps=0) on the running mean per seed"


def load_study(
    method: str,
    storage: str | optuna.storages.BaseStorage,
    study_name: str | None = None,
    sampler_seed: int = 0,
) -> optuna.Study:
    """Create or resume the method's study (``load_if_exists``); TPE with a seeded sampler.

    ``storage``: a URL (opened by ``open_storage``) or an opened storage.

    The study carries a MedianPruner (used only by objectives made with ``prune=True``). An
    empty study gets the method's defaults enqueued as its first trial.
    """
    name = study_name or default_study_name(method)
    sampler = optuna.samplers.TPESampler(seed=sampler_seed, n_startup_trials=8)
    study = optuna.create_study(
        study_name=name,
        storage=open_storage(storage) if isinstance(storage, str) else storage,
        direction="minimize",
        sampler=sampler,
        pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0),
        load_if_exists=True,
    )
    if not study.trials:
        study.enqueue_trial(default_params(method), skip_if_exists=True)
    return study


def complete_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The study's completed trials."""
    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


# ---- tuned configurations ----------------------------------------------------------------------
def save_tuned(
    method: str,
    study: optuna.Study,
    storage: str,
    path: Path | None = None,
    seeds: tuple[int, ...] = TUNING_SEEDS,
    episodes: int = EPISODES,
) -> Path:
    """Write the study's best hyperparameters with the settings that produced them (JSON)."""
    done = complete_trials(study)
    if not done:
        raise ValueError(f"study {study.study_name!r} has no completed trial")
    best = min(done, key=lambda t: t.value)
    hp = params_to_hyperparams(method, best.params)
    record = {
        "method": method,
        "hyperparams": hp,
        "study": {
            "storage": storage,
            "study_name": study.study_name,
            "sampler": "TPESampler(n_startup_trials=8), defaults enqueued first",
            "trials_complete": len(done),
            "trials_pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in study.trials),
            "trials_failed": sum(t.state == optuna.trial.TrialState.FAIL for t in study.trials),
            "trials_total": len(study.trials),
            "pruner": PRUNER_TEXT + " (pruned trials stopped early, never chosen)",
            "tuning_seeds": list(seeds),
            "episodes": episodes,
            "objective": OBJECTIVE_TEXT,
            "best_trial": best.number,
            "best_value_mm": 1000.0 * float(best.value),
            "best_per_seed_mm": [1000.0 * v for v in best.user_attrs.get("per_seed", [])],
            "best_return_rate": best.user_attrs.get("return_rate"),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        },
    }
    path = Path(path) if path is not None else TUNED_DIR / f"{method}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path
