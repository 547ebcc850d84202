"""Beyond the paper: learning a world that differs from the model, with the full-model prior.

``python benchmarks/beyond.py`` (from the repository root) runs five agents on the one-step env
for 200 balls, 5 seeds (100-104, the evaluation seeds; balls from seed + 1000), without noise
and with the robot noise profile, in the mismatched world of ``ttdrake.learning.worlds``:

- ``aprg``, ``prg``: the paper's critic, with the tuned hyperparameters
  (``ttdrake/learning/tuned/aprg.json``, ``prg.json``);
- ``aprg_prior``, ``prg_prior``: the same with the model-prior features (``critic_prior``);
- ``aprg_model``: APRG's tuned hyperparameters with the full-model prior
  (``critic_model``: the library's stroke physics from its nominal constants, refitted every 5
  balls, plus the network as a residual), no warm-up (it acts on the model from ball 1), the
  post-optimisation over the whole action box with 30 steps of 0.02 (the tuned 18 of 0.031
  stop short on a smooth model: 4.0 -> 2.2-3.0 mm on two seeds), 20 critic steps per ball.
  Hand-set in about ten one- and two-seed trials on serve (mismatch on the paper's bounces),
  not tuned further: less than the others' 61-trial Optuna budget.

Two worlds, each with the issue's layout ``{scenario: {method: {...}}}``:

- top level: the issue's world (the realistic bounce laws, racket restitution 10 % under the
  library's and its friction 0.3, the mount 1 deg off in beta, the observed hitting position
  10 mm off, drag +15 %, Magnus -15 %, the table 5 mm up); serve only (see ``oracle``);
- ``mismatch_on_paper_bounces``: the same mismatch applied to the paper's elastic bounces
  (racket restitution 0.9 instead of 1, friction 0.3 instead of 0), where the goals are within
  the action box's reach; serve, machine_fixed and recorded_rallies.

Per method: ``episodes_to_50mm`` (per seed the smallest k such that every mean over balls
j..j+19 with j >= k is below 50 mm, 200 if none; the median over seeds), ``last50_error_mm``,
``noisy_last50_error_mm`` (robot noise), ``act_ms_p99`` (one torch thread, the noise-free
runs' act() calls after ball 10), with the per-seed values in ``per_seed``. Per scenario,
``oracle``: the best error any action in the box reaches on 20 balls of that world (grid search,
then Nelder-Mead), the floor no learner can beat. ``worlds`` records the nominal constants the
model starts from and the world's. The landing-speed goals of the issue are not built yet: no
``speed`` key.

Resumable: every finished run is appended to ``beyond_runs.jsonl`` beside the output with the
agent config it played; a rerun skips those. ``--workers`` (default 2), ``--seeds``,
``--episodes``, ``--methods``, ``--scenarios`` and ``--out`` serve trials.
"""

from __future__ import annotations

import os

# One core per run (act_ms_p99 is a one-core figure): numba's threads, before anything imports it.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SEEDS = [100, 101, 102, 103, 104]
EPISODES = 200
METHODS = ("aprg", "prg", "aprg_prior", "prg_prior", "aprg_model")
# world key -> (bounce model, scenarios)
WORLDS = {
    "issue": ("realistic", ("serve",)),
    "mismatch_on_paper_bounces": ("paper", ("serve", "machine_fixed", "recorded_rallies")),
}
WINDOW = 20  # balls in the running mean of episodes_to_50mm
TARGET_MM = 50.0


def agent_config(method: str, bounce: str, seed: int):
    """The AprgConfig a method plays (module docstring)."""
    from ttdrake.learning.tuned import aprg_config, tuned_config

    base = "prg" if method.startswith("prg") else "aprg"
    hp = tuned_config(base)
    if method.endswith("_prior"):
        hp["critic_prior"] = True
    if method == "aprg_model":
        hp.update(critic_model=bounce, warmup=0, post_opt_radius=2.0, critic_steps=20)
        hp.update(post_opt_steps=30, post_opt_lr=0.02)  # a smooth model: a longer, finer ascent
    return aprg_config(base, hp, seed)


def episodes_to(errors_mm: np.ndarray, target: float = TARGET_MM, window: int = WINDOW) -> int:
    """The smallest k such that every mean over balls j..j+window-1 with j >= k is below
    ``target`` (k counts balls, warm-up included); len(errors) when there is none."""
    n = len(errors_mm)
    means = np.convolve(errors_mm, np.ones(window) / window, mode="valid")  # j = 0 .. n-window
    bad = np.flatnonzero(means >= target)
    if len(means) == 0:
        return n
    k = 0 if bad.size == 0 else int(bad[-1]) + 1
    return k if k < len(means) else n


def one_run(world: str, scenario: str, method: str, noise: str, seed: int, episodes: int) -> dict:
    import torch

    from ttdrake.learning.aprg import AprgAgent
    from ttdrake.learning.env import EnvConfig, make_problem
    from ttdrake.learning.loop import BALL_SEED_OFFSET, run_learning

    torch.set_num_threads(1)
    bounce = WORLDS[world][0]
    config = agent_config(method, bounce, seed)
    problem = make_problem(
        EnvConfig(scenario=scenario, bounce=bounce, mismatch="mismatched", noise=noise)
    )
    agent = AprgAgent(config)
    act_ms: list[float] = []
    act = agent.act

    def timed(*args, **kwargs):
        t = time.perf_counter()
        out = act(*args, **kwargs)
        act_ms.append(1e3 * (time.perf_counter() - t))
        return out

    agent.act = timed
    start = time.perf_counter()
    hist = run_learning(problem, agent, episodes, seed=seed + BALL_SEED_OFFSET)
    err = 1e3 * np.asarray(hist.goal_error)
    return {
        "world": world,
        "scenario": scenario,
        "method": method,
        "noise": noise,
        "seed": seed,
        "episodes": episodes,
        "agent": dataclasses.asdict(config),
        "goal_error_mm": err.tolist(),
        "last50_error_mm": float(err[-50:].mean()),
        "episodes_to_50mm": episodes_to(err),
        "act_ms_p99": float(np.percentile(act_ms[10:], 99)) if len(act_ms) > 10 else float("nan"),
        "theta": None if agent.model is None else agent.model.theta.tolist(),
        "wall_s": time.perf_counter() - start,
    }


def oracle(world: str, scenario: str, n: int = 20) -> dict:
    """The best goal error (mm) any action in the box reaches on n balls of the world."""
    from scipy.optimize import minimize

    from ttdrake.learning.env import EnvConfig, make_problem
    from ttdrake.learning.problem import Episodes

    problem = make_problem(
        EnvConfig(scenario=scenario, bounce=WORLDS[world][0], mismatch="mismatched")
    )
    ep = problem.sample(np.random.default_rng(7), n)
    axis = np.linspace(-1.0, 1.0, 21)
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 11), axis, axis, indexing="ij"), -1)
    grid = grid.reshape(-1, 3)
    best = []
    for i in range(n):

        def one(rows: int, i: int = i) -> Episodes:
            take = np.full(rows, i)
            return Episodes(
                index=ep.index[take],
                true_state=ep.true_state[take],
                observed_state=ep.observed_state[take],
                goal=ep.goal[take],
            )

        rng = np.random.default_rng(0)
        err = problem.execute(one(len(grid)), grid, rng).goal_error
        k = int(np.argmin(err))
        single = one(1)

        def error(a: np.ndarray, single: Episodes = single, rng=rng) -> float:
            return float(problem.execute(single, np.clip(a, -1, 1)[None], rng).goal_error[0])

        res = minimize(
            error,
            grid[k],
            method="Nelder-Mead",
            options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 300},
        )
        best.append(1e3 * min(float(res.fun), float(err[k])))
    return {
        "balls": n,
        "error_mm_median": float(np.median(best)),
        "error_mm_p90": float(np.percentile(best, 90)),
    }


def summarise(runs: dict, world: str, scenario: str, methods, seeds) -> dict:
    out = {}
    for m in methods:
        clean = [runs[(world, scenario, m, "none", s)] for s in seeds]
        noisy = [runs[(world, scenario, m, "robot", s)] for s in seeds]
        out[m] = {
            "episodes_to_50mm": float(np.median([r["episodes_to_50mm"] for r in clean])),
            "last50_error_mm": float(np.mean([r["last50_error_mm"] for r in clean])),
            "noisy_last50_error_mm": float(np.mean([r["last50_error_mm"] for r in noisy])),
            "act_ms_p99": float(np.mean([r["act_ms_p99"] for r in clean])),
            "per_seed": {
                "seeds": list(seeds),
                "episodes_to_50mm": [r["episodes_to_50mm"] for r in clean],
                "last50_error_mm": [r["last50_error_mm"] for r in clean],
                "noisy_last50_error_mm": [r["last50_error_mm"] for r in noisy],
                "act_ms_p99": [r["act_ms_p99"] for r in clean],
                "fitted_model": [r["theta"] for r in clean],
            },
        }
    return out


def world_record(world: str) -> dict:
    """The constants the model starts from (the library's) and the world's."""
    from ttdrake.learning.model_prior import FIT_NAMES, nominal_theta
    from ttdrake.learning.worlds import MISMATCHED
    from ttdrake.physics.config import PhysicsConfig

    bounce = WORLDS[world][0]
    nominal = PhysicsConfig.named(bounce)
    true = MISMATCHED.physics(bounce)
    return {
        "bounce": bounce,
        "mismatch": dataclasses.asdict(MISMATCHED),
        "nominal": {
            "flight": dataclasses.asdict(nominal.flight),
            "racket": dataclasses.asdict(nominal.bounce.racket),
        },  # fmt: skip
        "world": {
            "flight": dataclasses.asdict(true.flight),
            "racket": dataclasses.asdict(true.bounce.racket),
        },  # fmt: skip
        "model_fits": list(FIT_NAMES),
        "model_starts_from": nominal_theta(bounce).tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=SEEDS)
    parser.add_argument("--episodes", type=int, default=EPISODES)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--scenarios", nargs="+", default=None)
    parser.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=list(WORLDS))
    parser.add_argument("--out", type=Path, default=RESULTS / "beyond.json")
    args = parser.parse_args(argv)

    from ttdrake.learning.aprg import AprgConfig
    from ttdrake.learning.run_log import resume_records
    from ttdrake.scenarios.recorded import default_rallies_path

    cells = [
        (w, sc)
        for w in args.worlds
        for sc in WORLDS[w][1]
        if args.scenarios is None or sc in args.scenarios
    ]
    if not default_rallies_path().exists() and any(sc == "recorded_rallies" for _, sc in cells):
        reason = f"recorded data not found at {default_rallies_path()}"
        if os.environ.get("CI") == "true":
            raise SystemExit(f"beyond: {reason} (required under CI)")
        print(f"skipping recorded_rallies: {reason}", flush=True)
        cells = [(w, sc) for w, sc in cells if sc != "recorded_rallies"]

    log_path = args.out.with_name(args.out.stem + "_runs.jsonl")
    done: dict[tuple, dict] = {}
    for r in resume_records(log_path):  # a run whose line a kill cut is played again
        cfg = agent_config(r["method"], WORLDS[r["world"]][0], r["seed"])
        # a field added to AprgConfig since takes its default, as an agent file's does
        if r.get("episodes") == args.episodes and AprgConfig(**r["agent"]) == cfg:
            done[(r["world"], r["scenario"], r["method"], r["noise"], r["seed"])] = r
    jobs = [
        (w, sc, m, noise, s)
        for w, sc in cells
        for m in args.methods
        for noise in ("none", "robot")
        for s in args.seeds
        if (w, sc, m, noise, s) not in done
    ]
    print(f"{len(jobs)} runs to play ({len(done)} found in {log_path.name})", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log_path, "a") as log, ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(one_run, *job, args.episodes) for job in jobs]
        futures += [pool.submit(oracle, w, sc) for w, sc in cells]
        oracles = {}
        for k, future in enumerate(as_completed(futures), 1):
            r = future.result()
            if "balls" in r:  # an oracle
                continue
            done[(r["world"], r["scenario"], r["method"], r["noise"], r["seed"])] = r
            log.write(json.dumps(r) + "\n")
            log.flush()
            print(
                f"[{k:3d}/{len(futures)} {time.perf_counter() - start:6.0f} s] {r['world']} "
                f"{r['scenario']} {r['method']:10s} {r['noise']:5s} seed {r['seed']}: last50 "
                f"{r['last50_error_mm']:7.1f} mm, to 50 mm {r['episodes_to_50mm']:3d}, act p99 "
                f"{r['act_ms_p99']:5.1f} ms",
                flush=True,
            )
        for future, (w, sc) in zip(futures[len(jobs) :], cells, strict=True):
            oracles[(w, sc)] = future.result()

    result: dict = {}
    for w, sc in cells:
        block = summarise(done, w, sc, args.methods, args.seeds)
        block["oracle"] = oracles[(w, sc)]
        if w == "issue":
            result[sc] = block
        else:
            result.setdefault(w, {})[sc] = block
    result["worlds"] = {w: world_record(w) for w in args.worlds}
    result["wall_s"] = time.perf_counter() - start
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for w, sc in cells:
        block = result[sc] if w == "issue" else result[w][sc]
        print(f"{w} / {sc} (oracle {block['oracle']['error_mm_median']:.1f} mm median):")
        for m in args.methods:
            b = block[m]
            print(
                f"  {m:10s} to 50 mm {b['episodes_to_50mm']:5.1f} balls, last50 "
                f"{b['last50_error_mm']:6.1f} mm, noisy {b['noisy_last50_error_mm']:6.1f} mm, "
                f"act p99 {b['act_ms_p99']:5.1f} ms"
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
