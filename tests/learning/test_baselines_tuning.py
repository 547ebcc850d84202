"""Optuna tuning: the objective on a tiny budget, resuming a stored study, tuned configs."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import optuna
import pytest

from ttdrake.learning import tuning
from ttdrake.learning.tuning import (
    EVAL_SEEDS,
    METHODS,
    TUNING_SEEDS,
    complete_trials,
    load_study,
    make_objective,
    params_to_hyperparams,
    run_method,
    save_tuned,
    tuned_config,
)


def test_seeds_disjoint() -> None:
    assert len(TUNING_SEEDS) == len(EVAL_SEEDS) == 5
    assert not set(TUNING_SEEDS) & set(EVAL_SEEDS)


@pytest.mark.parametrize("method", METHODS)
def test_defaults_are_inside_the_search_space(method: str) -> None:
    # Optuna's FixedTrial warns (it does not raise) for a value outside a distribution
    defaults = tuning.default_params(method)

    def out_of_range(params) -> list[str]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            params_to_hyperparams(method, params)
        return [str(w.message) for w in caught if "out of the range" in str(w.message)]

    assert out_of_range(defaults) == []
    name, value = next((k, v) for k, v in defaults.items() if isinstance(v, float))
    assert out_of_range({**defaults, name: 1e9 * (abs(value) + 1.0)})  # the check is real


def test_objective_is_the_mean_of_the_seeds_last_errors(tmp_path: Path) -> None:
    seeds, episodes, last = (0, 1), 12, 4
    study = optuna.create_study(direction="minimize")
    study.enqueue_trial(tuning.default_params("ddpg"))
    study.optimize(make_objective("ddpg", seeds, episodes, last), n_trials=1)
    t = study.trials[0]
    hp = params_to_hyperparams("ddpg", t.params)
    runs = [run_method("ddpg", hp, s, episodes) for s in seeds]
    expected = [float(np.mean(r.goal_error[-last:])) for r in runs]
    assert t.user_attrs["per_seed"] == pytest.approx(expected, abs=1e-12)
    assert t.value == pytest.approx(np.mean(expected), abs=1e-12)


def test_study_resumes_from_sqlite_and_saves_tuned(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'study.db'}"
    objective = make_objective("a2c", seeds=(0,), episodes=8, last=4)
    first = load_study("a2c", url, "t")
    first.optimize(objective, n_trials=2)
    # A second process opening the same study sees both trials and adds to them.
    again = load_study("a2c", url, "t", sampler_seed=1)
    assert len(complete_trials(again)) == 2
    assert again.trials[0].params == tuning.default_params("a2c")  # enqueued defaults first
    again.optimize(objective, n_trials=1)
    assert len(complete_trials(load_study("a2c", url, "t"))) == 3

    path = save_tuned("a2c", again, url, path=tmp_path / "a2c.json")
    record = json.loads(path.read_text())
    assert record["study"]["trials_complete"] == 3
    assert record["study"]["study_name"] == "t"
    best = min(complete_trials(again), key=lambda t: t.value)
    assert record["study"]["best_value_mm"] == pytest.approx(1000 * best.value)
    assert tuned_config("a2c", tmp_path) == params_to_hyperparams("a2c", best.params)


def test_aprg_objective_runs_and_prg_has_no_post_optimisation() -> None:
    hp = params_to_hyperparams("prg", tuning.default_params("prg"))
    assert hp["post_opt_steps"] == 0
    cfg = tuning.aprg_config("prg", {**hp, "post_opt_steps": 30}, seed=5)
    assert cfg.post_opt_steps == 0 and cfg.seed == 5
    aprg = params_to_hyperparams("aprg", tuning.default_params("aprg"))
    small = {**aprg, "critic_steps": 5, "actor_steps": 5, "hidden": 32}
    run = run_method("aprg", small, seed=0, episodes=6)
    assert len(run.goal_error) == 6 and np.all(np.isfinite(run.goal_error))


def test_unknown_method_rejected() -> None:
    with pytest.raises(ValueError):
        tuned_config("acktr")
