"""One source for the flight model: a drag constant changed in ``ttdrake.physics.flight`` (the one
place it is written) reaches every consumer that takes the default, the compiled engine, the
one-step world, the controller's model, the EKF and the tracker, the hit prediction and the
perception systems, and the ground-truth generator. Each behaviour is checked against the same
consumer given the changed value explicitly (equal) and the old value (different), so a consumer
with its own copy of the constant fails here."""

from __future__ import annotations

import numpy as np
import pytest

from ttdrake.config.controller import ControllerConfig
from ttdrake.estimation.camera_model import default_stereo_rig
from ttdrake.estimation.ekf import BallEKF
from ttdrake.estimation.hit_prediction import predict_hit
from ttdrake.estimation.tracker import BallTracker
from ttdrake.learning.env import EnvConfig, make_problem
from ttdrake.physics import flight
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import fly_to_plane
from ttdrake.physics.table import HIT_PLANE_X
from ttdrake.scenarios.incoming import sample_incoming

K0 = flight.DEFAULT_K_DRAG
K1 = 1.3 * K0  # the changed constant
BALL = np.array([2.9, 0.1, 0.3, -7.0, -0.2, 1.5, 0.0, -40.0, 10.0])  # a rally ball, frame T


@pytest.fixture
def changed(monkeypatch):
    monkeypatch.setattr(flight, "DEFAULT_K_DRAG", K1)
    assert FlightParams().k_drag == K1


def _engine(physics: PhysicsConfig) -> np.ndarray:
    arrival = fly_to_plane(BALL, HIT_PLANE_X, physics)
    assert arrival.arrived[0]
    return np.r_[arrival.state[0], arrival.time[0]]


def _ekf(ekf: BallEKF) -> np.ndarray:
    ekf.initialize(0.0, BALL[:3], BALL[3:6], np.eye(3) * 1e-6)
    ekf.predict(0.2)
    return ekf.x.copy()


def _hit(params: FlightParams) -> np.ndarray:
    hp = predict_hit(0.0, BALL[:6], np.eye(6) * 1e-6, BALL[6:], params)
    assert hp.valid
    return np.r_[hp.p_TB, hp.v_TB, hp.t_hit]


def _incoming(params: FlightParams | None) -> np.ndarray:
    rng = np.random.default_rng(4)
    traj = (
        sample_incoming(rng)
        if params is None
        else sample_incoming(rng, PhysicsConfig(params, REALISTIC))
    )
    return np.r_[traj.t_hit, traj.t_bounce, traj.p[-1], traj.v[-1]]


def test_the_drag_constant_reaches_every_default(changed):
    explicit, old = FlightParams(k_drag=K1), FlightParams(k_drag=K0)
    consumers = {
        "engine": (
            _engine(PhysicsConfig()),
            _engine(PhysicsConfig(flight=explicit)),
            _engine(PhysicsConfig(flight=old)),
        ),
        "ekf": (_ekf(BallEKF()), _ekf(BallEKF(explicit)), _ekf(BallEKF(old))),
        "tracker": (
            _ekf(BallEKF(BallTracker().params)),
            _ekf(BallEKF(explicit)),
            _ekf(BallEKF(old)),
        ),
        "hit prediction (controller model)": (
            _hit(ControllerConfig().flight),
            _hit(explicit),
            _hit(old),
        ),
        "ground truth": (_incoming(None), _incoming(explicit), _incoming(old)),
    }
    for name, (default, same, before) in consumers.items():
        np.testing.assert_array_equal(default, same, err_msg=name)
        assert not np.allclose(default, before, rtol=1e-6, atol=1e-9), name  # drag matters
    # the one-step world and its scenario's legality flight, the controller's physics
    problem = make_problem(EnvConfig(scenario="machine_fixed"))
    assert problem.physics.flight.k_drag == problem.scenario.physics.flight.k_drag == K1
    assert ControllerConfig().physics().flight.k_drag == K1


def test_the_perception_systems_take_the_default(changed):
    from ttdrake.systems.perception import BallEstimatorSystem, HitPredictorSystem

    estimator = BallEstimatorSystem(default_stereo_rig(320, 256))
    tracker = estimator.CreateDefaultContext().get_abstract_state(0).get_value()
    assert isinstance(tracker, BallTracker) and tracker.params.k_drag == K1
    assert HitPredictorSystem()._params.k_drag == K1
