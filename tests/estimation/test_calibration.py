"""Stereo calibration and table pose from checkerboards rendered by Drake from known cameras."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

pytest.importorskip("pydrake")

from ttdrake.cli import calibrate as cli_calibrate  # noqa: E402
from ttdrake.estimation.calibration import Checkerboard, triangulation_bias  # noqa: E402
from ttdrake.estimation.camera_model import default_stereo_rig, load_calibration  # noqa: E402


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_a.T @ R_b) - 1.0) / 2.0, -1.0, 1.0))))


def test_calibrate_command_recovers_known_rig(tmp_path):
    parser = argparse.ArgumentParser()
    cli_calibrate.register(parser.add_subparsers())
    out = tmp_path / "calib.yaml"
    args = parser.parse_args(
        ["calibrate", str(tmp_path / "img"), "--out", str(out), "--simulate", "20"]
    )
    assert args.func(args) == 0
    rig = load_calibration(out)
    true = default_stereo_rig(640, 512)
    for est, ref in zip(rig.cameras, true.cameras, strict=True):
        assert est.fx == pytest.approx(ref.fx, rel=0.015)  # px
        assert est.fy == pytest.approx(ref.fy, rel=0.015)
        # the principal point is the least constrained by boards far from the camera
        assert abs(est.cx - ref.cx) < 10.0 and abs(est.cy - ref.cy) < 10.0  # px
        assert est.dist[0] == pytest.approx(ref.dist[0], abs=0.03)  # k1 = -0.08
        # camera pose in the table frame, from the board lying on the table
        assert np.linalg.norm(est.p_TC - ref.p_TC) < 0.06  # m, cameras 2.8 m from the table
        assert _angle_deg(est.R_TC, ref.R_TC) < 1.0
    # stereo extrinsics: the baseline (2.6 m)
    base_est = np.linalg.norm(rig.left.p_TC - rig.right.p_TC)
    base_ref = np.linalg.norm(true.left.p_TC - true.right.p_TC)
    assert base_est == pytest.approx(base_ref, rel=0.02)
    R_RL_est = rig.right.R_TC.T @ rig.left.R_TC
    R_RL_ref = true.right.R_TC.T @ true.left.R_TC
    assert _angle_deg(R_RL_est, R_RL_ref) < 0.5
    # What the tracker feels: exact pixels of the true cameras triangulated with the
    # calibration, over the flight volume (measured 2.7 mm median, 5.6 mm p95)
    bias = triangulation_bias(true, rig)
    assert np.median(bias) < 0.004 and np.percentile(bias, 95) < 0.010
    # The boards at the table's four quarters against the first of them alone (the same
    # images; one board, as the tool had before, left 4.5-7 mm median, up to 26 mm on a
    # perturbed rig: benchmarks/perception.py --realistic-only)
    board = Checkerboard()
    places = cli_calibrate.table_places(args.board_xy)
    assert len(places) == 4
    alone, _ = cli_calibrate.calibrate_directory(tmp_path / "img", board, places[0], 150.0)
    one = triangulation_bias(true, alone)
    assert np.median(bias) < 0.5 * np.median(one)
