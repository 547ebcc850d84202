"""Tune one method with Optuna: ``python benchmarks/tune.py --method aprg --trials 30``.

Run from the repository root. The study lives in ``--storage`` (default: SQLite at
benchmarks/results/optuna.db; any Optuna database URL works) under ``--study-name`` (default
``ttdrake-<method>-serve-paper-200ep``) and resumes where it stopped (``load_if_exists``).
Several processes, on one machine or several sharing a database, may run the same study at
once: give each a different ``--worker`` so their samplers differ. A killed worker's trial is
marked failed after 3 minutes without its heartbeat; on a server database (``postgresql://...``)
it is then re-queued with the same parameters for another worker (at most twice). ``--trials``
counts the trials this process runs; ``--timeout`` (s) stops it early after the trial in progress.
``--until-complete N`` runs until the study holds N completed trials (all workers together).
``--prune`` stops a trial after a seed when its running mean is worse than the median of earlier
trials' (optuna MedianPruner); completed trials are still full five-seed scores.
At the end the study's best configuration is written to ttdrake/learning/tuned/<method>.json
(``--no-save`` to skip). The objective and search spaces: ttdrake/learning/tuning.py.
"""

from __future__ import annotations

import argparse
import sys
import time

import optuna
import torch

from ttdrake.learning.tuning import (
    DEFAULT_STORAGE,
    METHODS,
    complete_trials,
    load_study,
    make_objective,
    save_tuned,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", required=True, choices=METHODS)
    ap.add_argument("--trials", type=int, default=30, help="trials this process runs")
    ap.add_argument("--until-complete", type=int, default=None, help="stop at N complete trials")
    ap.add_argument("--storage", default=DEFAULT_STORAGE, help="Optuna storage URL")
    ap.add_argument("--study-name", default=None)
    ap.add_argument("--worker", type=int, default=0, help="index of this worker (sampler seed)")
    ap.add_argument("--timeout", type=float, default=None, help="seconds; stop after that")
    ap.add_argument("--no-save", action="store_true", help="do not write the tuned JSON")
    ap.add_argument(
        "--prune", action="store_true", help="stop trials early that the median pruner rejects"
    )
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = load_study(args.method, args.storage, args.study_name, sampler_seed=0)
    # A resumed or parallel worker must not replay another's random start-up points.
    study.sampler = optuna.samplers.TPESampler(
        seed=1000 * args.worker + len(study.trials), n_startup_trials=8
    )

    def log(msg: str) -> None:
        print(time.strftime("%H:%M:%S"), msg, flush=True)

    objective = make_objective(args.method, log=log, prune=args.prune)
    t0 = time.monotonic()
    for _ in range(args.trials):
        if args.timeout is not None and time.monotonic() - t0 > args.timeout:
            log(f"timeout after {time.monotonic() - t0:.0f} s")
            break
        if args.until_complete is not None and len(complete_trials(study)) >= args.until_complete:
            break
        study.optimize(objective, n_trials=1, catch=(ValueError, RuntimeError))
    done = complete_trials(study)
    if done:
        best = min(done, key=lambda t: t.value)
        log(f"{args.method}: {len(done)} complete trials; best #{best.number} "
            f"{1000 * best.value:.1f} mm {best.params}")  # fmt: skip
        if not args.no_save:
            log(f"wrote {save_tuned(args.method, study, args.storage)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
