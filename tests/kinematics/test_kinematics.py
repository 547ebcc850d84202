"""KR6 model, IK and stroke trajectories (fast, seeded); the StrokePlanner system is tested in
tests/systems/test_stroke_planner_system.py."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix

from ttdrake.kinematics import analytic_ik as aik
from ttdrake.kinematics.ik import RacketIk
from ttdrake.kinematics.planner import (
    PlannerConfig,
    StrokePlanner,
    StrokeRequest,
    limit_violations,
)
from ttdrake.kinematics.robot import (
    Q_MAX,
    Q_MIN,
    Q_READY,
    QD_MAX,
    QDD_MAX,
    R_6R,
    X_TK,
    build_robot_model,
    p_6R,
)
from ttdrake.kinematics.trajectory import JointState
from ttdrake.physics.racket import racket_rotation

REQUEST = StrokeRequest(
    np.array([-0.2, 0.1, 0.3]), np.array([-5.0, 0.3, 0.5]), np.array([0.1, 0.15, 1.2]), 1.0
)


@pytest.fixture(scope="module")
def model():
    return build_robot_model()


@pytest.fixture(scope="module")
def planner(model):
    return StrokePlanner(model)


def _p_K(model, q, frame):
    return X_TK.inverse().multiply(model.X_TF(q, frame)).translation()


def test_model_loads_with_six_joints_and_ready_pose_is_free(model):
    assert model.plant.num_positions() == 6
    assert not model.has_collisions(Q_READY)
    assert np.all(Q_READY > Q_MIN) and np.all(Q_READY < Q_MAX)


def test_fk_matches_hand_computed_poses(model):
    # q = 0: arm stretched along x_B; wrist centre (link_5) at (0.025+0.455+0.420, 0, 0.4+0.035).
    q0 = np.zeros(6)
    np.testing.assert_allclose(_p_K(model, q0, "link_5"), [0.9, 0.0, 0.435], atol=1e-12)
    np.testing.assert_allclose(_p_K(model, q0, "link_6"), [0.98, 0.0, 0.435], atol=1e-12)
    # A1 = +90 deg turns about -z: the arm points along -y_B.
    q1 = np.array([np.pi / 2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(_p_K(model, q1, "link_5"), [0.0, -0.9, 0.435], atol=1e-12)
    # A2 = -90 deg lifts the upper arm vertical; the forearm then points up too (A3 = 0):
    # elbow at z 0.4 + 0.455, wrist 0.420 higher and 0.035 behind.
    q2 = np.array([0, -np.pi / 2, 0, 0, 0, 0])
    np.testing.assert_allclose(_p_K(model, q2, "link_3"), [0.025, 0, 0.855], atol=1e-12)
    np.testing.assert_allclose(_p_K(model, q2, "link_5"), [-0.01, 0, 1.275], atol=1e-12)
    # Racket frame at q = 0: the bracket pitched by 25 deg about y_6, R_6R = Ry(25 deg),
    # p_6R = Ry(25 deg) (0.03, 0, 0.15) = (0.03 c + 0.15 s, 0, 0.15 c - 0.03 s).
    X_KR = X_TK.inverse().multiply(model.X_TR(q0))
    c, s = np.cos(np.deg2rad(25.0)), np.sin(np.deg2rad(25.0))
    np.testing.assert_allclose(
        X_KR.translation(),
        [0.98 + 0.03 * c + 0.15 * s, 0.0, 0.435 + 0.15 * c - 0.03 * s],
        atol=1e-12,
    )
    np.testing.assert_allclose(
        X_KR.rotation().matrix(), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-12
    )
    np.testing.assert_allclose(X_KR.rotation().matrix(), R_6R, atol=1e-12)
    np.testing.assert_allclose(X_KR.translation() - [0.98, 0.0, 0.435], p_6R, atol=1e-12)


def test_wrist_centre_reach_is_0_9015(model):
    reach = 0.0
    for q3 in np.linspace(-0.3, 0.3, 601):
        p = _p_K(model, np.array([0.0, 0.0, q3, 0.0, 0.0, 0.0]), "link_5")
        reach = max(reach, np.hypot(p[0], p[1]))
    assert reach == pytest.approx(0.9015, abs=1e-4)
    assert aik.lengths().wrist_reach == pytest.approx(0.9015, abs=1e-4)


def test_closed_form_fk_matches_drake(model):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(Q_MIN, Q_MAX)
        R_K6, p_K6 = aik.flange_pose(q)
        X_K6 = X_TK.inverse().multiply(model.X_TF(q, "link_6"))
        np.testing.assert_allclose(p_K6, X_K6.translation(), atol=1e-12)
        np.testing.assert_allclose(R_K6, X_K6.rotation().matrix(), atol=1e-12)


def test_ik_round_trip(model):
    ik = RacketIk(model)
    rng = np.random.default_rng(4)
    for _ in range(10):
        R_TR = racket_rotation(rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), 0.05)
        p_TR = np.array([-0.22, rng.uniform(-0.5, 0.5), rng.uniform(0.15, 0.55)])
        X = RigidTransform(RotationMatrix(R_TR), p_TR)
        result = ik.solve(X, Q_READY)
        assert result.success, result.reason
        X_back = model.X_TR(result.q)
        np.testing.assert_allclose(X_back.translation(), p_TR, atol=2e-5)
        np.testing.assert_allclose(X_back.rotation().matrix(), R_TR, atol=2e-5)
        # Same pose again from the solution: the same configuration comes back.
        again = ik.solve(X, result.q)
        np.testing.assert_allclose(again.q, result.q, atol=1e-4)


def test_stroke_reaches_pose_and_velocity_at_hit_time(planner, model):
    plan = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    assert plan.feasible, plan.reason
    assert plan.t_hit == pytest.approx(REQUEST.t_hit, abs=1e-6)
    s = plan.trajectory.sample(plan.t_hit)
    X = model.X_TR(s.q)
    np.testing.assert_allclose(X.translation(), plan.target.X_TR.translation(), atol=1e-4)
    V = model.racket_spatial_velocity(s.q, s.qd)
    np.testing.assert_allclose(V, plan.target.V_TR, atol=1e-3)
    assert V[3] == pytest.approx(1.2, abs=1e-3)
    # Follow-through and return: the trajectory ends at rest in the ready pose.
    end = plan.trajectory.sample(plan.trajectory.t_end + 0.1)
    np.testing.assert_allclose(end.q, Q_READY, atol=1e-9)


def test_limits_respected_on_dense_samples(planner):
    plan = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    times = np.arange(0.0, plan.trajectory.t_end, 0.001)
    q, qd, qdd = plan.trajectory.sample_many(times)
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert np.all(np.abs(qd) <= QD_MAX + 1e-9)
    assert np.all(np.abs(qdd) <= QDD_MAX + 1e-9)
    assert limit_violations(q[::4], 0.004) == 0


def test_infeasible_strokes_are_rejected_with_a_reason(planner):
    start = JointState(Q_READY)
    far = StrokeRequest(np.array([-0.2, 1.6, 0.3]), REQUEST.v_TB, REQUEST.action, 1.0)
    plan = planner.plan(far, start, 0.0)
    assert not plan.feasible and plan.trajectory is None and "unreachable" in plan.reason
    soon = StrokeRequest(REQUEST.p_TB, REQUEST.v_TB, REQUEST.action, 0.1)
    plan = planner.plan(soon, start, 0.0)
    assert not plan.feasible and "too late" in plan.reason
    bad = StrokeRequest(REQUEST.p_TB, REQUEST.v_TB, np.array([0.6, 0.0, 1.0]), 1.0)
    assert "alpha" in planner.plan(bad, start, 0.0).reason


def test_speed_scale_keeps_the_path(model):
    slow = StrokePlanner(model, PlannerConfig(time_scale=0.5))
    fast = StrokePlanner(model)
    req_slow = StrokeRequest(REQUEST.p_TB, REQUEST.v_TB, REQUEST.action, 2.0)
    p_slow = slow.plan(req_slow, JointState(Q_READY), 0.0)
    p_fast = fast.plan(REQUEST, JointState(Q_READY), 0.0)
    assert p_slow.feasible and p_fast.feasible
    assert p_slow.t_hit == pytest.approx(2.0, abs=1e-6)
    t = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(
        p_slow.trajectory.positions(2.0 * t), p_fast.trajectory.positions(t), atol=1e-9
    )
    s_slow, s_fast = p_slow.trajectory.sample(2.0), p_fast.trajectory.sample(1.0)
    np.testing.assert_allclose(s_slow.qd, 0.5 * s_fast.qd, atol=1e-9)


def test_replan_from_mid_stroke_state(planner, model):
    first = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    s = first.trajectory.sample(0.3)
    refined = StrokeRequest(
        REQUEST.p_TB + np.array([0.0, 0.02, -0.02]), REQUEST.v_TB, REQUEST.action, 1.01
    )
    second = planner.plan(refined, s, 0.3, first.q_hit)
    assert second.feasible, second.reason
    s2 = second.trajectory.sample(0.3)
    np.testing.assert_allclose(s2.q, s.q, atol=1e-9)
    np.testing.assert_allclose(s2.qd, s.qd, atol=1e-9)
    X = model.X_TR(second.trajectory.sample(1.01).q)
    np.testing.assert_allclose(X.translation(), second.target.X_TR.translation(), atol=1e-4)


def test_model_loads_in_meshcat(model):
    from pydrake.geometry import MeshcatVisualizer, StartMeshcat
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from ttdrake.models import model_path

    try:
        meshcat = StartMeshcat()
    except RuntimeError as err:  # no free port in a sandbox: nothing to test here
        pytest.skip(f"Meshcat could not start: {err}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    for name in ("kr6r900sixx.urdf", "racket.sdf", "table.sdf", "ball.sdf"):
        parser.AddModels(str(model_path(name)))
    plant.Finalize()
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.ForcedPublish(diagram.CreateDefaultContext())
    assert "<html" in meshcat.StaticHtml().lower()


def test_ruckig_segments_become_exact_numpy_splines():
    # Random start states (with braking), exact-duration and velocity-interface segments: the
    # numpy copy evaluates Ruckig's own cubics to round-off everywhere.
    from ruckig import ControlInterface, Ruckig, Synchronization, Trajectory

    from ttdrake.kinematics.trajectory import RuckigBackend, spline_from_ruckig

    rng = np.random.default_rng(7)
    backend = RuckigBackend()
    for i in range(30):
        start = JointState(
            Q_READY + rng.normal(0, 0.3, 6),
            rng.uniform(-0.5, 0.5, 6) * QD_MAX,
            rng.uniform(-0.5, 0.5, 6) * QDD_MAX,
        )
        inp = backend._input(start)
        if i % 3 == 2:
            inp.control_interface = ControlInterface.Velocity
            inp.synchronization = Synchronization.Time
            inp.target_velocity = np.zeros(6)
            inp.target_acceleration = np.zeros(6)
        else:
            inp.target_position = Q_READY + rng.normal(0, 0.5, 6)
            inp.target_velocity = rng.uniform(-0.5, 0.5, 6) * QD_MAX
            if i % 3 == 1:
                inp.minimum_duration = 2.0
        traj = Trajectory(6)
        Ruckig(6).calculate(inp, traj)
        spline = spline_from_ruckig(traj)
        assert spline.duration == pytest.approx(traj.duration, abs=1e-12)
        taus = np.linspace(0.0, traj.duration, 301)
        ours = np.hstack(spline.evaluate(taus))
        ref = np.array([np.concatenate(traj.at_time(t)) for t in taus])
        np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_trajectory_is_plain_data_and_copies(planner):
    import copy

    plan = planner.plan(REQUEST, JointState(Q_READY), 0.0)
    clone = copy.deepcopy(plan.trajectory)
    t = np.linspace(0.0, plan.trajectory.t_end, 50)
    np.testing.assert_array_equal(clone.positions(t), plan.trajectory.positions(t))
    for seg in plan.trajectory.segments:
        assert isinstance(seg.knots, np.ndarray) and seg.p.dtype == np.float64


def test_collision_screen_never_clears_a_collision(model):
    # The bound is a true lower bound on SceneGraph's distances, so a configuration it clears
    # is collision free; on random configurations it must also clear most free ones.
    from ttdrake.kinematics.collision import CollisionScreen

    screen = CollisionScreen(model)
    rng = np.random.default_rng(11)
    q = rng.uniform(Q_MIN, Q_MAX, (400, 6))
    bound = screen.lower_bound(q)
    for qi, b in zip(q, bound, strict=True):
        pairs = model.query_object(qi).ComputeSignedDistancePairwiseClosestPoints(10.0)
        d = min(p.distance for p in pairs)
        if d > 0.0:  # (penetration depths are not distances: only the sign matters there)
            assert b <= d + 1e-9
    collided = np.array([model.has_collisions(qi) for qi in q])
    assert collided.any() and not np.any(collided & (bound > 0.0))
    assert np.mean(bound[~collided] > 0.0) > 0.85


def test_screen_along_a_path_never_clears_a_collision(model):
    """Conservative advancement: along dense joint-space paths that run into the table, the
    pedestal and the arm itself, every sample SceneGraph finds in collision is a suspect (the
    samples the screen skips are proven clear, never a colliding one)."""
    from ttdrake.kinematics.collision import CollisionScreen

    screen = CollisionScreen(model)
    rng = np.random.default_rng(12)
    # reach[j] bounds how far joint j can move any point of the covers, per radian: the arm's
    # reach plus the racket for A1, the wrist-to-blade distance for A6.
    assert 1.0 < screen.reach[0] < 1.5 and 0.15 < screen.reach[5] < 0.4
    assert np.all(np.diff(screen.reach) <= 1e-12)
    collided_total = 0
    for _ in range(12):
        a, b = rng.uniform(Q_MIN, Q_MAX, (2, 6))
        q = a + np.linspace(0.0, 1.0, 300)[:, None] * (b - a)
        suspects = set(screen.suspects_along(q).tolist())
        collided = [k for k in range(len(q)) if model.has_collisions(q[k])]
        collided_total += len(collided)
        assert set(collided) <= suspects
    assert collided_total > 50
    # A slow stroke near the ready pose: clear throughout, and the screen proves it.
    q = Q_READY + np.linspace(0.0, 0.3, 400)[:, None] * np.array([1.0, 0.5, -0.5, 1.0, 1.0, 1.0])
    assert len(screen.suspects_along(q)) == 0
    assert not any(model.has_collisions(qi) for qi in q[::20])


def test_hit_spin_is_about_the_normal_only_and_spares_a2(planner, model):
    from ttdrake.kinematics.ik import hit_joint_velocity_with_normal_spin
    from ttdrake.kinematics.planner import racket_target

    target = racket_target(REQUEST)
    q = planner.ik.solve(target.X_TR, Q_READY, polish=False).q
    n = target.X_TR.rotation().matrix()[:, 0]
    qd0, s0 = hit_joint_velocity_with_normal_spin(model, q, target.V_TR, n, 0.0)
    qd, spin = hit_joint_velocity_with_normal_spin(model, q, target.V_TR, n, 3.0)
    assert s0 == 0.0 and abs(spin) <= 3.0
    V = model.racket_spatial_velocity(q, qd)
    np.testing.assert_allclose(V[3:], target.V_TR[3:], atol=1e-9)  # linear velocity kept
    np.testing.assert_allclose(V[:3], spin * n, atol=1e-9)  # rotation about the normal only
    # The face's normal velocity is the same at every point of the blade.
    R = target.X_TR.rotation().matrix()
    for r in (0.07 * R[:, 1], 0.07 * R[:, 2], -0.05 * R[:, 1] + 0.05 * R[:, 2]):
        assert np.dot(V[3:] + np.cross(V[:3], r), n) == pytest.approx(np.dot(V[3:], n), abs=1e-12)
    # The choice never asks more of the slowest joint than the spin-free solution.
    assert np.max(np.abs(qd) / QDD_MAX) <= np.max(np.abs(qd0) / QDD_MAX) + 1e-12


def test_follow_through_brakes_each_joint_over_its_shortest_distance():
    """Unsynchronised braking: from v0 with zero acceleration, a jerk-limited stop at limits
    (a, j) takes v0 / a + a / j and covers v0 (v0 / a + a / j) / 2 (a symmetric velocity ramp),
    for every joint on its own, whatever the other joints do."""
    from ttdrake.kinematics.trajectory import RuckigBackend

    backend = RuckigBackend()
    v0 = np.array([2.0, 1.0, -4.0, 3.0, -5.0, 8.0])  # rad/s
    q0 = np.zeros(6)
    seg = backend.to_rest(JointState(q0, v0))
    np.testing.assert_allclose(seg.end.qd, 0.0, atol=1e-9)
    a, j = backend.qdd_max, backend.qddd_max
    assert np.all(np.abs(v0) > a**2 / j)  # every joint reaches its acceleration limit
    distance = np.sign(v0) * np.abs(v0) * (np.abs(v0) / a + a / j) / 2.0
    np.testing.assert_allclose(seg.end.q - q0, distance, rtol=1e-9, atol=1e-12)
    # the slowest joint (A2 here) sets the segment's length; the others are at rest before it
    assert seg.duration == pytest.approx(np.max(np.abs(v0) / a + a / j), rel=1e-9)
    times = np.linspace(0.0, seg.duration, 400)
    q, qd, _ = seg.evaluate(times)
    stopped = times > (np.abs(v0[2]) / a[2] + a[2] / j[2]) + 1e-6
    np.testing.assert_allclose(qd[stopped, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(q[stopped, 2], distance[2], atol=1e-9)


def test_blade_roll_search_rescues_strokes_without_changing_the_hit(model):
    """Rolling the blade about its normal (on top of the paper's gamma) moves the wrist but not
    the bounce: the rolled plans hit with the paper's normal, blade centre and racket velocity,
    and the search only ever adds feasible strokes to those of the paper's roll (or turns a
    single-segment stroke into a wind-up at another roll)."""
    from ttdrake.kinematics.planner import racket_target
    from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
    from ttdrake.scenarios import make_scenario

    rng = np.random.default_rng(3)
    balls = make_scenario("serve").sample(rng, 40)
    hit = np.asarray(balls.hit_state)
    actions = np.stack(
        [
            rng.uniform(*ALPHA_RANGE, 40),
            rng.uniform(*BETA_RANGE, 40),
            rng.uniform(*SPEED_RANGE, 40),
        ],
        axis=1,
    )
    paper_only = StrokePlanner(model, PlannerConfig(roll_offsets_deg=()))
    searching = StrokePlanner(model)
    start = JointState(Q_READY)
    rescued = 0
    for i in range(len(hit)):
        # Short leads (0.45 s) so that the paper's roll is often too slow.
        request = StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], 0.45)
        base = paper_only.plan(request, start, 0.0)
        plan = searching.plan(request, start, 0.0)
        if base.feasible:
            # the same roll, unless the search found a wind-up stroke at another roll where
            # the paper's roll has only the single segment (a wind-up at any roll comes first)
            assert plan.feasible
            assert plan.roll == 0.0 or (plan.q_wind is not None and base.q_wind is None)
            continue
        if not plan.feasible:
            assert "every other blade roll" in plan.reason
            continue
        rescued += 1
        assert plan.roll != 0.0
        paper = racket_target(request)
        s = plan.trajectory.sample(plan.t_hit)
        X = model.X_TR(s.q)
        R, R0 = X.rotation().matrix(), paper.X_TR.rotation().matrix()
        np.testing.assert_allclose(X.translation(), paper.X_TR.translation(), atol=1e-4)
        np.testing.assert_allclose(R[:, 0], R0[:, 0], atol=1e-6)  # the same face normal
        # The blade is rolled about that normal by exactly plan.roll.
        assert np.arctan2(R[:, 1] @ R0[:, 2], R[:, 1] @ R0[:, 1]) == pytest.approx(
            plan.roll, abs=1e-6
        )
        V = model.racket_spatial_velocity(s.q, s.qd)
        np.testing.assert_allclose(V[3:], paper.V_TR[3:], atol=1e-3)
        assert abs(np.dot(np.cross(V[:3], R[:, 0]), R[:, 0])) < 1e-9
    assert rescued >= 3


def _serve_requests(seed: int, n: int, physics: str = "paper"):
    """n serve hitting states with uniform actions, started 0.10 s after the launch (as
    benchmarks/planning.py draws them), in the named world ("paper" or "realistic")."""
    from ttdrake.physics.racket import ALPHA_RANGE, BETA_RANGE, SPEED_RANGE
    from ttdrake.scenarios import make_scenario

    rng = np.random.default_rng(seed)
    balls = make_scenario("serve", physics=physics).sample(rng, n)
    hit, t_flight = np.asarray(balls.hit_state), np.asarray(balls.hit_time)
    actions = np.stack(
        [rng.uniform(*ALPHA_RANGE, n), rng.uniform(*BETA_RANGE, n), rng.uniform(*SPEED_RANGE, n)],
        axis=1,
    )
    return [StrokeRequest(hit[i, :3], hit[i, 3:6], actions[i], t_flight[i] - 0.1) for i in range(n)]


def _commands(plan) -> np.ndarray:
    traj = plan.trajectory
    return traj.positions(
        traj.t_start + 0.004 * np.arange(int((traj.t_end - traj.t_start) / 0.004) + 2)
    )


def test_rsi_window_rejects_strokes_that_leave_it_and_the_roll_search_finds_others(model):
    """The controller takes corrections only within +-90 deg of the start pose (Q_READY): a
    paper-roll plan that leaves the window is rejected naming the joint and its excursion (the
    number is the segment's exact extremum), the roll search plans it at another roll inside
    the window, and no accepted plan on 80 seeded serve draws leaves it (without the window,
    some do). Realistic-world serves: their low balls are the ones that push the arm towards the
    window's edge (seeds 1 and 2 hold a few such strokes from the ready pose)."""
    import re

    window = np.deg2rad(90.0)
    paper_free = StrokePlanner(model, PlannerConfig(rsi_start=None, roll_offsets_deg=()))
    paper = StrokePlanner(model, PlannerConfig(roll_offsets_deg=()))
    free = StrokePlanner(model, PlannerConfig(rsi_start=None))
    searching = StrokePlanner(model)
    start = JointState(Q_READY)
    pattern = (
        r"outside the RSI correction window: A(\d) reaches (-?\d+\.\d) deg from the start pose "
        r"(.+) \(window \+-90 deg\)"
    )
    rejected = outside_without = 0
    for request in _serve_requests(1, 40, "realistic") + _serve_requests(2, 40, "realistic"):
        plan = searching.plan(request, start, 0.0)
        if plan.feasible:
            q = _commands(plan)
            assert np.all(np.abs(q - Q_READY) <= window + 1e-9)
            for seg in plan.trajectory.segments:
                lo, hi = seg.position_extrema()
                assert np.all(lo >= Q_READY - window - 1e-9) and np.all(
                    hi <= Q_READY + window + 1e-9
                )
        unbounded = free.plan(request, start, 0.0)
        if unbounded.feasible and np.any(np.abs(_commands(unbounded) - Q_READY) > window):
            outside_without += 1
        base = paper_free.plan(request, start, 0.0)
        if not base.feasible or np.all(np.abs(_commands(base) - Q_READY) <= window):
            continue
        why = paper.plan(request, start, 0.0)
        assert not why.feasible
        m = re.fullmatch(pattern, why.reason)
        assert m, why.reason
        j, reach = int(m.group(1)) - 1, float(m.group(2))
        extremes = [
            np.rad2deg(e[j] - Q_READY[j])
            for s in base.trajectory.segments
            for e in s.position_extrema()
        ]
        extremes.append(np.rad2deg(base.q_hit[j] - Q_READY[j]))  # "at the hit"
        assert min(abs(reach - e) for e in extremes) < 0.051 and abs(reach) > 90.0
        rejected += 1
        # The roll search either plans it inside the window (checked above) or says why not.
        assert plan.feasible and plan.roll != 0.0 or "every other blade roll" in plan.reason
    assert rejected >= 2 and outside_without >= 2


def test_planner_config_rejects_bad_values():
    for bad in (
        {"time_scale": 0.0},
        {"time_scale": 1.5},
        {"control_period": -0.004},
        {"roll_offsets_deg": (0.0,)},
        {"roll_offsets_deg": (float("nan"),)},
        {"roll_offsets_deg": (200.0,)},
        {"rsi_window_rad": 0.0},
        {"rsi_window_rad": 4.0},
        {"rsi_start": (0.0,) * 5},
        {"rsi_start": (float("nan"),) * 6},
    ):
        with pytest.raises(ValueError):
            PlannerConfig(**bad)


def test_segment_position_extrema_are_exact():
    """JerkSpline.position_extrema against dense sampling of Ruckig segments that overshoot
    (a hit velocity pointing away from the start makes joints pass their end positions)."""
    from ttdrake.kinematics.trajectory import RuckigBackend

    backend = RuckigBackend()
    rng = np.random.default_rng(5)
    overshoots = 0
    for _ in range(20):
        target = JointState(Q_READY + rng.normal(0.0, 0.4, 6), rng.normal(0.0, 1.5, 6) * 0.3)
        for seg in (
            backend.to_state(JointState(Q_READY), target, minimum_duration=0.9),
            backend.to_rest(target),
        ):
            q = seg.evaluate(np.linspace(0.0, seg.duration, 20001))[0]
            lo, hi = seg.position_extrema()
            np.testing.assert_allclose(lo, q.min(axis=0), atol=1e-7)
            np.testing.assert_allclose(hi, q.max(axis=0), atol=1e-7)
            # An extremum inside the segment, not at its ends: the case the roots are for.
            overshoots += np.any(hi > np.maximum(q[0], q[-1]) + 1e-3) or np.any(
                lo < np.minimum(q[0], q[-1]) - 1e-3
            )
    assert overshoots >= 10
