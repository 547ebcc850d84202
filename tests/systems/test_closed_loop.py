"""The closed loop in simulation: cameras -> perception -> APRG -> planner -> arm -> ball, played
ball by ball by the episode loop; its decision rule and its decision delay."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.kinematics.kr6 import Q_READY
from ttdrake.kinematics.planner import StrokePlanner, StrokeRequest
from ttdrake.kinematics.robot import build_robot_model
from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.scenarios import make_scenario
from ttdrake.systems.aprg_policy import DecisionRule
from ttdrake.systems.closed_loop import ScenarioBalls, build_simulated_loop
from ttdrake.systems.episodes import run_episodes
from ttdrake.systems.sim_plant import SimPlantConfig
from ttdrake.systems.stroke_planner import StrokePlannerSystem

TIMING = ("frame_cpu_ms", "decision_cpu_ms", "committed_decision_cpu_ms", "wall_s", "train_s")


@pytest.fixture(scope="module")
def robot():
    return build_robot_model()


def _agent(seed: int = 0) -> AprgAgent:
    # a short warm-up so that a few balls also exercise the learnt policy and the post-opt
    return AprgAgent(AprgConfig(seed=seed, warmup=2, critic_steps=20, actor_steps=5))


def _play(robot, episodes: int, seed: int = 0, **plant):
    torch.set_num_threads(1)
    agent = _agent(seed)
    loop = build_simulated_loop(agent, SimPlantConfig(world="paper", seed=seed, **plant))
    balls = ScenarioBalls(make_scenario("machine_fixed", physics="paper"), seed)
    return run_episodes(loop, agent, balls, episodes, model=robot), agent


@pytest.fixture(scope="module")
def played(robot):
    return _play(robot, 4)


def test_the_loop_sees_decides_plans_and_hits(played):
    results, agent = played
    for r in results:
        assert r.decisions >= 1 and r.plans >= 1
        assert r.stroked and r.hit, r.reason  # the arm's racket met the ball
        assert r.executed_collisions == 0 and r.controller_clamps == 0
        assert r.racket_tracking_error < 0.003  # m: the simulated arm follows the plan
        assert r.hit_prediction_error < 0.03  # m, the prediction the executed stroke used
        # the tracker followed the return: its landing within centimetres of the truth, or (a
        # short return it picked up only after the bounce) no estimate at all
        if r.returned or np.isfinite(r.landing_estimate_error):
            assert r.landing_estimate_error < 0.1, r.landing_estimate_error
        assert r.learned and np.all(np.isfinite(r.reward_params))
        assert r.sim_s > 0.5 and len(r.frame_cpu_ms) > 20
    assert agent.episodes_seen == len(results)
    errors = [r.landing_estimate_error for r in results if np.isfinite(r.landing_estimate_error)]
    assert len(errors) >= 2 and np.median(errors) < 0.03


def test_a_run_is_deterministic_for_its_seed(robot, played):
    again, _ = _play(robot, 4)
    for a, b in zip(played[0], again, strict=True):
        da, db = a.to_json(), b.to_json()
        for key in TIMING:
            da.pop(key), db.pop(key)
        assert json.dumps(da, sort_keys=True) == json.dumps(db, sort_keys=True)  # NaN == NaN


def test_rendered_cameras_close_the_loop(robot):
    """The same loop on rendered images (RgbdSensor, the arm and racket in the scene; the
    detector on the images): the ball is seen, predicted and hit."""
    results, _ = _play(robot, 1, cameras="rendered", rig=default_stereo_rig(480, 384))
    r = results[0]
    assert r.decisions >= 1 and r.stroked and r.hit, r.reason
    assert r.hit_prediction_error < 0.04


class _Prediction(LeafSystem):
    def __init__(self, values):
        super().__init__()
        self._values = values  # [(t_from, vector 18)]
        self.DeclareVectorOutputPort("hit_prediction", 18, self._calc)

    def _calc(self, context, out: BasicVector) -> None:
        v = [vec for t, vec in self._values if context.get_time() >= t]
        out.SetFromVector(v[-1] if v else np.zeros(18))


def _prediction(t_hit: float, y: float, sigma_p: float = 0.002) -> np.ndarray:
    v = np.zeros(18)
    v[0], v[1] = 1.0, t_hit
    v[2:11] = [-0.2, y, 0.3, -4.0, 0.1, 0.4, 0.0, 0.0, 0.0]
    v[11], v[12:15], v[15:18] = 0.001, sigma_p, 0.02
    return v


def test_decision_rule_waits_for_a_change_beyond_the_uncertainty():
    rule = DecisionRule(change_sigma=2.0, min_interval_s=0.04, stop_before_hit_s=0.1)
    first = _prediction(1.0, 0.10)
    none = np.full(18, np.nan)
    assert rule.worth_deciding(0.2, first, none, np.nan)  # a ball's first prediction
    assert not rule.worth_deciding(0.3, first, first, 0.2)  # nothing new
    small = _prediction(1.0, 0.10 + 0.003)  # 1.5 sigma: noise
    assert not rule.worth_deciding(0.3, small, first, 0.2)
    moved = _prediction(1.0, 0.10 + 0.005)  # 2.5 sigma
    assert rule.worth_deciding(0.3, moved, first, 0.2)
    assert not rule.worth_deciding(0.22, moved, first, 0.2)  # the worker is still busy
    assert not rule.worth_deciding(0.95, moved, first, 0.2)  # too close to the hit
    later = _prediction(1.003, 0.10)  # the hit time moved by 3 sigma
    assert rule.worth_deciding(0.3, later, first, 0.2)


REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


def _planner_on_a_constant_request(system: StrokePlannerSystem):
    """(simulator, the system's context): ``system`` fed REQUEST, the arm measured at ready."""
    builder = DiagramBuilder()
    builder.AddSystem(system)
    stroke = builder.AddSystem(ConstantVectorSource(REQUEST.as_vector()))
    arm = builder.AddSystem(ConstantVectorSource(Q_READY))
    builder.Connect(stroke.get_output_port(), system.GetInputPort("stroke"))
    builder.Connect(arm.get_output_port(), system.GetInputPort("arm.position_measured"))
    sim = Simulator(builder.Build())
    return sim, system.GetMyContextFromRoot(sim.get_context())


def test_a_decision_takes_over_exactly_one_decision_delay_later(robot):
    """A plan made at tick t takes over at t + L + D: the commands before follow the previous
    plan (here: holding the ready pose), those from then on the new one, without a jump."""
    latency, delay = 0.012, 0.04
    system = StrokePlannerSystem(
        StrokePlanner(robot), command_latency_s=latency, decision_delay_s=delay
    )
    sim, ctx = _planner_on_a_constant_request(system)
    commands = []
    for k in range(40):
        sim.AdvanceTo(k * 0.004)
        commands.append(system.GetOutputPort("arm.position_commanded").Eval(ctx).copy())
    record = system.memory(ctx).records[0]
    assert record.feasible and record.t == 0.0
    assert record.t_start == pytest.approx(latency + delay)
    plan = record.plan.trajectory
    for k, q in enumerate(commands[1:], start=1):
        # the command written at tick t_{k-1} acts at t_{k-1} + T + L = t_k + L
        t_act = k * 0.004 + latency
        want = Q_READY if t_act < record.t_start - 1e-9 else plan.sample(t_act).q
        np.testing.assert_allclose(q, want, atol=1e-12)
    assert not np.allclose(commands[-1], Q_READY)  # the stroke did start


def test_the_controller_models_the_world_it_is_in_unless_told_otherwise():
    from ttdrake.systems.controller import ControllerConfig

    loop = build_simulated_loop(_agent(), SimPlantConfig(world="paper"))
    assert loop.controller.config.model == "paper"
    mismatch = build_simulated_loop(
        _agent(), SimPlantConfig(world="paper"), ControllerConfig(model="realistic")
    )
    assert mismatch.controller.config.model == "realistic"
    with pytest.raises(ValueError, match="bounce"):
        ControllerConfig(model="rubber")
    with pytest.raises(ValueError, match="cameras"):
        SimPlantConfig(cameras="infrared")


def test_decisions_stop_once_their_plan_would_start_in_the_committed_swing():
    rule = DecisionRule(commit_lead_s=0.04)
    # the ball's first decision at 0.2 s, its committed swing starting at 0.7 s
    assert not rule.committed(0.5, 0.7, 0.2)  # its plan starts at 0.54 s: before the swing
    assert rule.committed(0.66, 0.7, 0.2)  # at 0.70 s: the swing is under way
    assert rule.committed(0.8, 0.7, 0.2)
    assert not rule.committed(0.8, 0.1, 0.2)  # an earlier ball's stroke
    assert not rule.committed(0.8, np.nan, 0.2)  # nothing planned yet
    assert not DecisionRule().committed(0.8, 0.7, 0.2)  # the rule off
    with pytest.raises(ValueError, match="commit_lead_s"):
        DecisionRule(commit_lead_s=-0.01)


def test_the_planner_reports_when_the_committed_swing_starts(robot):
    """A wind-up plan's commit time is its swing start; a single segment's the hit time less the
    swing the hit would need; NaN before the first plan."""
    from ttdrake.kinematics.planner import PlannerConfig
    from ttdrake.kinematics.wind_up import planner_swing_time

    for wind_up in (True, False):
        planner = StrokePlanner(robot, PlannerConfig(wind_up=wind_up))
        system = StrokePlannerSystem(planner)
        sim, ctx = _planner_on_a_constant_request(system)
        port = system.GetOutputPort("stroke_commit_time")
        assert np.isnan(port.Eval(ctx)[0])
        sim.AdvanceTo(0.008)
        plan = system.memory(ctx).records[0].plan
        commit = port.Eval(ctx)[0]
        swing = planner_swing_time(planner, plan.qd_hit)
        assert commit == pytest.approx(plan.t_hit - swing, abs=1e-6)
        if wind_up:
            assert plan.q_wind is not None and commit == pytest.approx(plan.t_swing, abs=1e-9)
        else:
            assert plan.q_wind is None
        assert 0.15 <= plan.t_hit - commit < 0.5  # s: a swing's length


def test_absolute_change_thresholds_ignore_the_prediction_std():
    """With thresholds, a moved estimate is acted on by how much it moved, whatever its std: an
    honest filter's 5 cm std must not hold back a 2 cm move of the hit."""
    rule = DecisionRule(change_threshold=(0.004, 0.012, 0.12), change_sigma=4.0)
    first = _prediction(1.0, 0.10, sigma_p=0.05)
    assert rule.worth_deciding(0.3, _prediction(1.0, 0.12, sigma_p=0.05), first, 0.2)
    assert not rule.worth_deciding(0.3, _prediction(1.0, 0.11, sigma_p=0.05), first, 0.2)
    assert rule.worth_deciding(0.3, _prediction(1.005, 0.10, sigma_p=0.05), first, 0.2)
    by_sigma = DecisionRule(change_sigma=4.0)  # 4 x 5 cm: the 2 cm move is ignored
    assert not by_sigma.worth_deciding(0.3, _prediction(1.0, 0.12, sigma_p=0.05), first, 0.2)
