"""The tuned hyperparameters (``ttdrake/learning/tuned/*.json``) and the method names, without
the tuning machinery: what the core (``ttdrake simulate``, the closed loop, ``ttdrake learn``'s
benchmarks) reads needs neither optuna nor stable-baselines3, the ``[baselines]`` extra that
``ttdrake.learning.tuning`` and ``ttdrake.learning.baselines`` need to tune and train."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ttdrake.config.loader import load_typed
from ttdrake.learning.aprg import AprgConfig

#: the stable-baselines3 methods of the comparison (``ttdrake.learning.baselines`` trains them)
BASELINE_METHODS: tuple[str, ...] = ("ddpg", "td3", "sac", "ppo", "a2c", "trpo", "her")
#: every method with a tuned record: APRG, PRG (APRG without post-optimisation) and the baselines
METHODS: tuple[str, ...] = ("aprg", "prg", *BASELINE_METHODS)
TUNED_DIR = Path(__file__).resolve().parent / "tuned"


def aprg_config(method: str, hyperparams: dict[str, Any], seed: int) -> AprgConfig:
    """AprgConfig from a hyperparameter dict, read by the typed configuration loader (an unknown
    field or a bad value is a ``ConfigError`` naming it); "prg" forces post_opt_steps = 0."""
    hp = dict(hyperparams)
    if method == "prg":
        hp["post_opt_steps"] = 0
    hp["seed"] = seed
    return load_typed(AprgConfig, hp, where=f"{method} hyperparameters")


def tuned_record(method: str, directory: Path | None = None) -> dict[str, Any]:
    """The whole tuned record of ``method`` (hyperparameters and study settings)."""
    path = Path(directory or TUNED_DIR) / f"{method}.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"no tuned configuration for {method!r} at {path}; run benchmarks/tune.py --method "
            f"{method}"
        )
    return json.loads(path.read_text())


def tuned_config(method: str, directory: Path | None = None) -> dict[str, Any]:
    """The tuned hyperparameters of ``method`` (run_method's dict) from ttdrake/learning/tuned."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    return dict(tuned_record(method, directory)["hyperparams"])


__all__ = [
    "BASELINE_METHODS",
    "METHODS",
    "TUNED_DIR",
    "aprg_config",
    "tuned_config",
    "tuned_record",
]
