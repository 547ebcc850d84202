"""The perception chain as Drake systems on images rendered by RgbdSensors."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pydrake")

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from ttdrake.estimation.camera_model import default_stereo_rig  # noqa: E402
from ttdrake.estimation.image_effects import ImageEffectsConfig  # noqa: E402
from ttdrake.scenarios.incoming import sample_incoming  # noqa: E402
from ttdrake.systems.camera_sim import add_simulated_cameras  # noqa: E402
from ttdrake.systems.perception import add_perception  # noqa: E402


def test_diagram_tracks_rendered_ball_and_predicts_hit():
    rig = default_stereo_rig(480, 384)
    traj = sample_incoming(np.random.default_rng(7))
    effects = ImageEffectsConfig(noise_sigma=8.0, exposure_s=1e-3, drop_probability=0.05)
    builder = DiagramBuilder()
    # a second orange ball lies still on the table during the whole run
    _, ports, _ = add_simulated_cameras(
        builder,
        rig,
        traj,
        effects,
        seed=3,
        distractors={"distractor_ball": np.array([0.6, -0.4, 0.02])},
    )
    systems = add_perception(builder, rig, ports, params=traj.params)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    t_end = traj.t_hit - 0.12
    sim.AdvanceTo(t_end)
    est = (
        systems["estimator"]
        .GetOutputPort("ball_estimate")
        .Eval(systems["estimator"].GetMyContextFromRoot(ctx))
    )
    assert est.valid
    p, v, _ = traj.state(est.t)
    assert np.linalg.norm(est.p_TB - p) < 0.01  # m
    assert np.linalg.norm(est.v_TB - v) < 0.15  # m/s
    hit_ctx = systems["hit_predictor"].GetMyContextFromRoot(ctx)
    hit = systems["hit_predictor"].GetOutputPort("hit_prediction").Eval(hit_ctx)
    vec = systems["hit_predictor"].GetOutputPort("hit_state").Eval(hit_ctx)
    assert hit.valid and np.all(np.isfinite(vec)) and vec[0] == 1.0
    p_h, v_h, _ = traj.hit_state()
    assert np.linalg.norm(hit.p_TB - p_h) < 0.03  # m, at 480 x 384 px
    assert abs(hit.t_hit - traj.t_hit) < 0.01  # s
    assert np.linalg.norm(hit.v_TB - v_h) < 0.2  # m/s
