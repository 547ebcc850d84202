"""Closed-loop benchmark: the full diagram learning online, against the one-step environment.

    NUMBA_NUM_THREADS=1 python benchmarks/closed_loop.py [--episodes 200] [--seeds 0 1 2]

For each seed: the serve scenario in the realistic world, 200 balls through the whole diagram
(fast cameras: the true ball projected into the rig with the detector's measured pixel error
and drop rate; perception, APRG with the tuned values of ttdrake/learning/tuned/aprg.json and
the model-prior critic, learning online; the stroke planner; the simulated arm on its RSI
controller model; the ball met by the racket the arm actually moves). Beside it, in the same
run: the one-step environment with the identical AprgConfig, seed, ball sequence (episode i's
ball from ``default_rng((seed, i))``) and world, noise "none", with the planner's constraint
(``executable``: a stroke the arm cannot make is re-planned at the nearest one it can, from the
ready pose at the lead the diagram's first plans had), learning from its ideal racket.

Figures (means over seeds at the top level, each seed's under ``per_seed``):

- ``last50_error_mm``: mean true goal error over episodes 151-200 (misses counted with their
  crossing point, as in the learning benchmark); ``env_last50_error_mm`` the environment's;
- ``stroke_accepted_fraction_last50``: episodes whose final decision's stroke was planned (not
  rejected; at the nearest executable action where the request was not), last 50;
- ``miss_fraction``: balls the racket did not meet; ``executed_collisions``: arm samples in
  collision by Drake's query on the motion the simulated arm executed (not the planner's check);
- ``racket_tracking_error_mm_at_hit_median`` (the arm's racket vs the plan at the planned hit),
  ``hit_prediction_error_mm_median`` (the prediction the executed plan used vs the true ball at
  the hitting plane), ``landing_estimate_error_mm_median`` (the tracker's landing of the return
  vs the truth, where it picked the return up before the bounce);
- ``controller_cpu_ms_p50/_p99/_max``: the frame loop's thread CPU time per camera frame from
  the first estimate to the hit (detection or triangulation, tracker, hit prediction, the
  policy's decision check); ``decision_latency_ms_p99``: a decision's CPU time (act() + plan),
  the time the decision worker needs from a new prediction to a committed plan;
  ``decision_budget_ms`` and ``decision_overrun_fraction`` (decisions over it), also among the
  decisions whose plan was committed (``committed_decision_overrun_fraction``: only those act
  too early in the simulation when they overrun; a rejected one changes nothing);
- ``sim_s_per_episode`` (launch to the landing of the return), ``wall_s_per_episode_no_render``
  (the same span on the wall clock), ``train_s_per_episode`` (between balls),
  ``wall_s_per_episode_render`` (a short run with rendered cameras, seed 0);
- ``calibrated_cameras.last50_error_mm``: seed 0 again, the controller given the rig the
  calibration tool found from rendered boards (``ttdrake calibrate --simulate``) instead of the
  true one.

Targets (the closed-loop issue): last50_error_mm <= 2.5 env_last50_error_mm,
stroke_accepted_fraction_last50 >= 0.9, executed_collisions == 0, wall_s_per_episode_no_render <=
sim_s_per_episode, controller_cpu_ms_p99 <= 6.7 (the 150 fps camera frame).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ttdrake.estimation.camera_model import default_stereo_rig, load_calibration
from ttdrake.kinematics.robot import build_robot_model
from ttdrake.learning.aprg import AprgAgent
from ttdrake.learning.problem import Episodes, OneStepProblem, action_to_normalised
from ttdrake.learning.tuned import aprg_config, tuned_config
from ttdrake.physics.config import PhysicsConfig
from ttdrake.scenarios import make_scenario
from ttdrake.systems.closed_loop import ScenarioBalls, build_simulated_loop
from ttdrake.systems.episodes import EpisodeResult, run_episodes
from ttdrake.systems.sim_plant import SimPlantConfig

RESULTS = Path(__file__).resolve().parent / "results"
SCENARIO = "serve"
WORLD = "realistic"  # --world paper: the paper's elastic bounces (another results file)


def agent_config(seed: int):
    return dataclasses.replace(aprg_config("aprg", tuned_config("aprg"), seed), critic_prior=True)


def run_diagram(seed, episodes, robot, cameras="fast", controller_rig=None, log=print):
    agent = AprgAgent(agent_config(seed))
    rig = default_stereo_rig(640, 512)
    plant = SimPlantConfig(world=WORLD, cameras=cameras, rig=rig, seed=seed)
    loop = build_simulated_loop(agent, plant, controller_rig=controller_rig)
    balls = ScenarioBalls(make_scenario(SCENARIO, physics=WORLD), seed)
    t0 = time.perf_counter()

    def progress(r: EpisodeResult, done: list[EpisodeResult]) -> None:
        if len(done) % 10 == 0 or len(done) == episodes:
            recent = np.mean([d.goal_error for d in done[-10:]]) * 1e3
            log(
                f"  seed {seed} {cameras}: ball {len(done):3d}/{episodes}, last-10 error "
                f"{recent:6.1f} mm, {time.perf_counter() - t0:6.0f} s"
            )

    return run_episodes(loop, agent, balls, episodes, model=robot, progress=progress)


def run_env(seed: int, episodes: int, plan_lead_s: float) -> list[float]:
    """The one-step environment on the diagram's ball sequence; its goal errors (m)."""
    agent = AprgAgent(agent_config(seed))
    scenario = make_scenario(SCENARIO, physics=WORLD)
    problem = OneStepProblem(
        scenario=scenario,
        physics=PhysicsConfig.named(WORLD),
        noise=None,
        executable=True,
        plan_lead_s=plan_lead_s,
    )
    balls = ScenarioBalls(scenario, seed)
    rng = np.random.default_rng((seed, 10**6))  # unused without noise; execute wants one
    errors = []
    for i in range(episodes):
        d = balls.draw(i)
        ep = Episodes(
            index=np.array([i]),
            true_state=d.hit_state[None],
            observed_state=d.hit_state[None],
            goal=d.goal[None],
            hit_time=np.array([d.hit_time]),
        )
        action = agent.act(d.hit_state, d.goal)
        res = problem.execute(ep, action_to_normalised(action)[None], rng)
        agent.observe(d.hit_state, d.goal, res.executed_action[0], res.reward_params[0])
        agent.train()
        errors.append(float(res.goal_error[0]))
    return errors


def _reasons(reasons) -> dict[str, int]:
    """Rejection reasons by their kind (the text before the first number or colon)."""
    out: dict[str, int] = {}
    for reason in reasons:
        kind = reason.split(":")[0].split(" (")[0].strip() or "(none)"
        out[kind] = out.get(kind, 0) + 1
    return out


def _median(values) -> float:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    return float(np.median(v)) if v.size else float("nan")


def summarise(results: list[EpisodeResult], decision_budget_ms: float) -> dict:
    last = results[-50:]
    frames = np.concatenate([r.frame_cpu_ms for r in results if r.frame_cpu_ms] or [[np.nan]])
    decisions = np.concatenate([r.decision_cpu_ms for r in results if r.decision_cpu_ms] or [[]])
    committed = np.concatenate(
        [r.committed_decision_cpu_ms for r in results if r.committed_decision_cpu_ms] or [[]]
    )
    leads = [r.first_plan_lead_s for r in results if r.stroked]
    return {
        "last50_error_mm": 1e3 * float(np.mean([r.goal_error for r in last])),
        "last50_return_rate": float(np.mean([r.returned for r in last])),
        "stroke_accepted_fraction_last50": float(np.mean([r.accepted for r in last])),
        "fallback_fraction_last50": float(np.mean([r.fallback for r in last])),
        "final_rejections_last50": _reasons(r.reason for r in last if not r.accepted),
        "miss_fraction": float(np.mean([not r.hit for r in results])),
        "executed_collisions": int(sum(r.executed_collisions for r in results)),
        "controller_clamps": int(sum(r.controller_clamps for r in results)),
        "racket_tracking_error_mm_at_hit_median": 1e3
        * _median(r.racket_tracking_error for r in results),
        "hit_prediction_error_mm_median": 1e3 * _median(r.hit_prediction_error for r in results),
        "landing_estimate_error_mm_median": 1e3
        * _median(r.landing_estimate_error for r in results),
        "landing_estimate_fraction": float(
            np.mean([np.isfinite(r.landing_estimate_error) for r in results if r.hit])
        ),
        "controller_cpu_ms_p50": float(np.nanpercentile(frames, 50)),
        "controller_cpu_ms_p99": float(np.nanpercentile(frames, 99)),
        "controller_cpu_ms_max": float(np.nanmax(frames)),
        "decision_latency_ms_p50": float(np.percentile(decisions, 50)),
        "decision_latency_ms_p99": float(np.percentile(decisions, 99)),
        "decision_budget_ms": decision_budget_ms,
        "decision_overrun_fraction": float(np.mean(decisions > decision_budget_ms)),
        "committed_decision_overrun_fraction": float(
            np.mean(committed > decision_budget_ms) if committed.size else 0.0
        ),
        "decisions_per_ball": float(np.mean([r.decisions for r in results])),
        "sim_s_per_episode": float(np.mean([r.sim_s for r in results])),
        "wall_s_per_episode_no_render": float(np.mean([r.wall_s for r in results])),
        "train_s_per_episode": float(np.mean([r.train_s for r in results])),
        "first_plan_lead_s_median": _median(leads),
        "goal_error_mm": [1e3 * r.goal_error for r in results],
    }


def calibrated_rig(seed: int):
    """The rig the calibration tool finds from rendered checkerboard views."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "calib.yaml"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "ttdrake.cli",
                "calibrate",
                str(Path(tmp) / "img"),
                "--simulate",
                "24",
                "--seed",
                str(seed),
                "--out",
                str(out),
            ],
            check=True,
        )
        return load_calibration(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--render-episodes", type=int, default=2)
    parser.add_argument("--world", choices=("realistic", "paper"), default="realistic")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-extras", action="store_true", help="skip rendered and calibrated")
    args = parser.parse_args(argv)
    global WORLD
    WORLD = args.world
    if args.out is None:
        name = "closed_loop.json" if WORLD == "realistic" else f"closed_loop_{WORLD}_world.json"
        args.out = RESULTS / name
    torch.set_num_threads(1)
    robot = build_robot_model()
    t_start = time.perf_counter()
    per_seed = {}
    budget = 1e3 * build_budget()
    for seed in args.seeds:
        results = run_diagram(seed, args.episodes, robot)
        summary = summarise(results, budget)
        lead = summary["first_plan_lead_s_median"]
        env_errors = run_env(seed, args.episodes, plan_lead_s=lead)
        summary["env_last50_error_mm"] = 1e3 * float(np.mean(env_errors[-50:]))
        summary["env_goal_error_mm"] = [1e3 * e for e in env_errors]
        summary["env_plan_lead_s"] = lead
        per_seed[str(seed)] = summary
        print(
            f"seed {seed}: {summary['last50_error_mm']:.1f} mm (env "
            f"{summary['env_last50_error_mm']:.1f} mm)",
            flush=True,
        )
    keys = [k for k, v in next(iter(per_seed.values())).items() if isinstance(v, int | float)]
    out = {k: float(np.mean([s[k] for s in per_seed.values()])) for k in keys}
    out["executed_collisions"] = int(sum(s["executed_collisions"] for s in per_seed.values()))
    if not args.no_extras:
        render = run_diagram(args.seeds[0], args.render_episodes, robot, cameras="rendered")
        out["wall_s_per_episode_render"] = float(np.mean([r.wall_s for r in render]))
        out["sim_s_per_episode_render"] = float(np.mean([r.sim_s for r in render]))
        rig = calibrated_rig(0)
        calibrated = run_diagram(args.seeds[0], args.episodes, robot, controller_rig=rig)
        out["calibrated_cameras"] = {
            "last50_error_mm": 1e3 * float(np.mean([r.goal_error for r in calibrated[-50:]])),
            "seed": args.seeds[0],
        }
    out["per_seed"] = per_seed
    accepted = out["stroke_accepted_fraction_last50"]
    wall, sim = out["wall_s_per_episode_no_render"], out["sim_s_per_episode"]
    out["targets"] = {
        "last50_error_mm <= 2.5 * env_last50_error_mm": out["last50_error_mm"]
        <= 2.5 * out["env_last50_error_mm"],
        "stroke_accepted_fraction_last50 >= 0.9": accepted >= 0.9,
        "executed_collisions == 0": out["executed_collisions"] == 0,
        "wall_s_per_episode_no_render <= sim_s_per_episode": wall <= sim,
        "controller_cpu_ms_p99 <= 6.7": out["controller_cpu_ms_p99"] <= 6.7,
    }
    out["setup"] = {
        "scenario": SCENARIO,
        "world": WORLD,
        "episodes": args.episodes,
        "seeds": args.seeds,
        "cameras": "fast (projected, 0.45 px RMS, 5 % drops), 640 x 512, 150 fps",
        "agent": "APRG, tuned values (ttdrake/learning/tuned/aprg.json), model-prior critic",
        "machine": f"{platform.machine()} {platform.processor()}",
        "load_average": list(os.getloadavg()),
        "torch_threads": torch.get_num_threads(),
        "wall_time_s": time.perf_counter() - t_start,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, default=float) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "per_seed"}, indent=2))
    return 0


def build_budget() -> float:
    from ttdrake.systems.controller import ControllerConfig

    return ControllerConfig().decision_delay_s


if __name__ == "__main__":
    sys.exit(main())
