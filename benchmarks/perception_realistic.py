"""Realistic mode of the perception benchmark: what real cameras and real balls do to the chain.

``benchmarks/perception.py`` renders balls with the true cameras and scores the tracker with the
true flight model. Here neither is exact, the way they are not on a real table.

What is simulated (every draw from the one seed):

- The rig. The true cameras are the nominal ``default_stereo_rig(640, 512)`` moved per camera by
  up to ``RIG_SHIFT_M`` along each axis of T, turned by ``RIG_TURN_RAD`` (about a degree, random
  axis) and with the focal length scaled by up to ``RIG_FOCAL_SCALE``; they keep the nominal lens
  distortion, which the calibration must find. The tracker never sees this rig: it gets what the
  project's calibration tool (``ttdrake calibrate``'s library functions) recovers from
  ``CALIBRATION_VIEWS`` checkerboard views and the board lying at its four places on the table
  (``ttdrake calibrate``'s default), rendered (VTK) and
  distorted with the true rig, as ``benchmarks/closed_loop.py``'s ``calibrated_rig`` does with
  the nominal one. Its pixel noise and gates are ``TriangulationConfig.for_rig`` of that rig with
  the detector's measured error (here the pixel noise drawn below, as its 2-D RMS: what a user
  measures on their detector) and the calibration's recorded RMS, as a user would set them.
- The balls. Starts from the ``serve`` scenario (launches) and ``recorded_rallies`` (real ball
  states just after real hits, ``IncomingBalls.start_state``), half each (serve only when the
  recorded data are absent). Each ball flies with model mismatch: the drag and Magnus constants
  each scaled by a factor uniform in ``MODEL_SCALE``, the table surface ``surface_z`` uniform
  within +-``SURFACE_OFFSET_M`` of z_T = 0, net up (``simulate.sample_flight``). A ball kept
  must still cross the hitting plane inside the scenario's hit window without touching the net;
  the others are redrawn (counted). The same balls are used at both frame rates.
- The pixels. Each frame (synchronous cameras, random phase) each camera reports the true centre
  projected with the TRUE rig and its distortion, plus Gaussian noise of ``pixel_noise_px`` per
  axis, or nothing with the fast cameras' drop probability (``FastCameraConfig``, the rendered
  benchmark's dropped fraction) or when the ball is out of view (``sim_cameras``). No image is
  rendered: the detections go straight to triangulation (with the calibrated rig) and the
  ``BallTracker`` built for the frame rate with the scenario's nominal flight and bounce model
  (it knows nothing of the mismatch).

What each figure means (per frame rate, ``"150"`` and ``"25"`` fps):

- ``hit_position_error_mm_median``, ``hit_velocity_error_mps_median``: ``predict_hit`` from the
  last estimate made at least ``lead_s`` (perception.py's ``PREDICTION_LEAD_S``) before the ball
  reaches the hitting plane x_T = ``HIT_PLANE_X``, against the true state there; median over the
  flights that have one.
- ``position_nees_median``, ``velocity_nees_median``: e^T P^-1 e (3 dof) of the estimate's
  position and velocity with its covariance blocks, over every valid estimate in the last
  ``NEES_WINDOW_S`` before the hit, all flights pooled. A consistent filter gives chi-square(3),
  median 2.37; above the band the filter is overconfident, below it underconfident.
- ``spin_error_vs_zero_guess``: median over flights of the predicted spin's error at the hit,
  the part perpendicular to the true velocity (the part that bends the flight), divided by the
  median of the same error for a guess of zero spin (below 1: the spin fit helps).
- ``track_valid_fraction``: the share of flights with a valid hit prediction at least ``lead_s``
  before the hit.
- Beside them: ``calibration_rms_px`` (the largest of the tool's left, right and stereo RMS
  reprojection errors, which the tracker's pixel noise uses), ``calibration`` (each calibrated
  camera against the true one, and ``triangulation_bias_mm_*``: exact pixels of the true rig
  triangulated with the calibrated one over the flight volume, the error in T the calibration
  alone leaves), ``frames_*_fraction`` (of all frames: both cameras saw the ball, the stereo
  gate passed a point, the tracker's gate took it, an estimate was out), ``per_scenario``,
  ``targets`` (bounds, value, met) and ``per_flight`` (mismatch factors, errors, counts).

Targets (``TARGETS``) are reported with whether each is met; nothing is tuned to meet them.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ttdrake.cli.calibrate import TABLE_PLACES, calibrate_directory, simulate_images
from ttdrake.estimation.calibration import Checkerboard, triangulation_bias
from ttdrake.estimation.camera_model import CameraModel, StereoRig, default_stereo_rig
from ttdrake.estimation.hit_prediction import HitPrediction, predict_hit
from ttdrake.estimation.kernels import warm_up
from ttdrake.estimation.tracker import BallTracker
from ttdrake.estimation.triangulation import TriangulationConfig, triangulate
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.physics.simulate import sample_flight
from ttdrake.physics.table import HIT_PLANE_X
from ttdrake.scenarios import make_scenario
from ttdrake.systems.sim_cameras import FastCameraConfig, project_detections

RATES_HZ = (150.0, 25.0)  # Hz, the frame rates scored
RESOLUTION = (640, 512)  # px, the nominal rig's image size
RIG_SHIFT_M = 0.03  # m, largest shift of a true camera along each axis of T
RIG_TURN_RAD = math.radians(1.0)  # rad, turn of a true camera (about a random axis)
RIG_FOCAL_SCALE = 0.01  # largest relative change of a true camera's focal length
CALIBRATION_VIEWS = 24  # board views, as closed_loop.calibrated_rig's `--simulate 24`
BOARD_XY = TABLE_PLACES  # m, the board's places on the table: `ttdrake calibrate`'s default
PIXEL_NOISE_PX = 1.5  # px, per-axis std of a real ball's detected centre (1 to 2 px)
MODEL_SCALE = (0.85, 1.15)  # range of the factors on the drag and on the Magnus constant
SURFACE_OFFSET_M = 0.01  # m, largest offset of the real table surface from z_T = 0
NEES_WINDOW_S = 0.3  # s, estimates this close before the hit enter the NEES
TRUTH_GRID_S = 1.0e-3  # s, sampling of a true flight when looking for the plane crossing
TRUTH_T_MAX_S = 3.0  # s, a ball not at the plane by then is redrawn
NEES_BAND = (1.18, 4.73)  # the band both NEES medians should lie in

#: per frame rate: figure -> (lowest, highest) acceptable value (None: no bound)
TARGETS: dict[str, dict[str, tuple[float | None, float | None]]] = {
    "150": {
        "hit_position_error_mm_median": (None, 10.0),
        "hit_velocity_error_mps_median": (None, 0.1),
        "position_nees_median": NEES_BAND,
        "velocity_nees_median": NEES_BAND,
        "spin_error_vs_zero_guess": (None, 0.8),
        "track_valid_fraction": (0.9, None),
    },
    "25": {
        "position_nees_median": NEES_BAND,
        "velocity_nees_median": NEES_BAND,
        "track_valid_fraction": (0.8, None),
    },
}


# -- the rig -------------------------------------------------------------------------------------


def perturbed_rig(nominal: StereoRig, rng: np.random.Generator) -> StereoRig:
    """The cameras that really hang there: each nominal camera shifted, turned and with its
    focal length changed (module docstring); distortion and principal point kept."""
    cams = []
    for cam in nominal.cameras:
        axis = rng.normal(size=3)
        turn = cv2.Rodrigues(axis / np.linalg.norm(axis) * RIG_TURN_RAD)[0]  # rotation vector
        scale = 1.0 + rng.uniform(-RIG_FOCAL_SCALE, RIG_FOCAL_SCALE)
        cams.append(
            dataclasses.replace(
                cam,
                fx=cam.fx * scale,
                fy=cam.fy * scale,
                R_TC=cam.R_TC @ turn,
                p_TC=cam.p_TC + rng.uniform(-RIG_SHIFT_M, RIG_SHIFT_M, 3),
            )
        )
    return StereoRig(left=cams[0], right=cams[1], calibration_rms_px=0.0)


def calibrate(true_rig: StereoRig, seed: int) -> tuple[StereoRig, dict]:
    """The rig the calibration tool recovers from boards rendered by ``true_rig``, and a report
    of the calibration (RMS figures, its error against the true rig)."""
    board = Checkerboard()
    with tempfile.TemporaryDirectory() as tmp:
        simulate_images(Path(tmp), CALIBRATION_VIEWS, board, seed, BOARD_XY, rig=true_rig)
        rig, calib = calibrate_directory(Path(tmp), board, BOARD_XY, true_rig.left.rate_hz)
    errors = {}
    for est, true in zip(rig.cameras, true_rig.cameras, strict=True):
        cos = 0.5 * (np.trace(est.R_TC.T @ true.R_TC) - 1.0)
        errors[true.name] = {
            "position_error_mm": 1e3 * float(np.linalg.norm(est.p_TC - true.p_TC)),
            "rotation_error_deg": math.degrees(math.acos(min(max(cos, -1.0), 1.0))),
            "focal_error_percent": 100.0 * float(est.fx / true.fx - 1.0),
        }
    bias_mm = 1e3 * triangulation_bias(true_rig, rig)
    report = {
        "views": CALIBRATION_VIEWS,
        "rms_left_px": calib.rms_left_px,
        "rms_right_px": calib.rms_right_px,
        "rms_stereo_px": calib.rms_stereo_px,
        "rms_px": rig.calibration_rms_px,
        "calibrated_vs_true": errors,
        # exact pixels of the true rig triangulated with the calibrated one, over the volume
        # the balls fly through: the error the calibration alone leaves in frame T
        "triangulation_bias_mm_median": float(np.median(bias_mm)),
        "triangulation_bias_mm_p95": float(np.percentile(bias_mm, 95)),
    }
    return rig, report


def _at_rate(rig: StereoRig, rate_hz: float) -> StereoRig:
    def cam(c: CameraModel) -> CameraModel:
        return dataclasses.replace(c, rate_hz=rate_hz)

    return dataclasses.replace(rig, left=cam(rig.left), right=cam(rig.right))


# -- the balls -----------------------------------------------------------------------------------


def mismatched_physics(nominal: PhysicsConfig, rng: np.random.Generator) -> PhysicsConfig:
    """The physics a real ball flies with: drag and Magnus constants scaled, the table surface
    offset (module docstring)."""
    f = nominal.flight
    flight = FlightParams(
        k_drag=f.k_drag * rng.uniform(*MODEL_SCALE),
        k_magnus=f.k_magnus * rng.uniform(*MODEL_SCALE),
        gravity=f.gravity,
    )
    dz = rng.uniform(-SURFACE_OFFSET_M, SURFACE_OFFSET_M)
    return dataclasses.replace(
        nominal, flight=flight, table=dataclasses.replace(nominal.table, surface_z=dz)
    )


def fly_to_hit(start: np.ndarray, physics: PhysicsConfig) -> tuple[float, np.ndarray, tuple] | None:
    """(t_hit, state at the hitting plane, contact kinds) of a true flight from ``start``, the
    crossing located by bisection inside the 1 ms sample before it; None if it never crosses
    towards the robot."""
    grid = np.arange(0.0, TRUTH_T_MAX_S, TRUTH_GRID_S)
    flight = sample_flight(start, grid, physics)
    x = flight.p[:, 0]
    k = np.flatnonzero((x[:-1] > HIT_PLANE_X) & (x[1:] <= HIT_PLANE_X))
    if k.size == 0:
        return None
    k = int(k[0])
    before = flight.state[k]
    lo, hi = 0.0, TRUTH_GRID_S
    for _ in range(40):  # 1 ms / 2^40: far below a ball's travel that matters
        mid = 0.5 * (lo + hi)
        x_mid = sample_flight(before, [mid], physics).p[0, 0]
        lo, hi = (mid, hi) if x_mid > HIT_PLANE_X else (lo, mid)
    tau = 0.5 * (lo + hi)
    hit = sample_flight(before, [tau], physics).state[0]
    contacts = zip(flight.contact_kind, flight.contact_t, strict=True)
    kinds = tuple(kind for kind, t in contacts if t <= grid[k])
    return float(grid[k] + tau), hit, kinds


def draw_flights(
    scenarios: dict[str, object], n: int, rng: np.random.Generator
) -> tuple[list[dict], dict]:
    """``n`` true flights split evenly over the scenarios, each with its own mismatch; balls
    that miss the hit window or touch the net under the mismatch are redrawn. Returns the
    flights and per-scenario counts (kept, redrawn)."""
    names = list(scenarios)
    want = {name: n // len(names) + (i < n % len(names)) for i, name in enumerate(names)}
    flights, counts = [], {}
    for name in names:
        sc = scenarios[name]
        kept = redrawn = 0
        while kept < want[name]:
            balls = sc.sample(rng, want[name] - kept)
            for start in balls.start_state:
                physics = mismatched_physics(sc.physics, rng)
                try:
                    arrival = fly_to_hit(start, physics)
                except ValueError:  # the start lies inside the offset table: not a real ball
                    arrival = None
                ok = arrival is not None and "net" not in arrival[2]
                ok = ok and bool(sc.window.contains(arrival[1][None])[0])
                if not ok:
                    redrawn += 1
                    continue
                t_hit, hit, kinds = arrival
                flights.append(
                    {
                        "scenario": name,
                        "start": np.asarray(start, float),
                        "physics": physics,
                        "nominal": sc.physics,
                        "t_hit": t_hit,
                        "hit": hit,
                        "table_contacts": kinds.count("table"),
                    }
                )
                kept += 1
        counts[name] = {"flights": kept, "redrawn_under_mismatch": redrawn}
    return flights, counts


# -- one flight through the chain ----------------------------------------------------------------


def track_flight(
    flight: dict,
    true_rig: StereoRig,
    calibrated: StereoRig,
    tri: TriangulationConfig,
    cameras: FastCameraConfig,
    seed: int,
    lead_s: float,
) -> dict:
    """Run one true flight through pixels, triangulation, tracker and hit prediction at the
    rigs' frame rate; the flight's figures (errors, NEES samples, counts)."""
    rate = calibrated.left.rate_hz
    rng = np.random.default_rng(seed)
    t_hit = flight["t_hit"]
    times = np.arange(rng.uniform(0.0, 1.0 / rate), t_hit, 1.0 / rate)
    truth = sample_flight(flight["start"], times, flight["physics"])
    nominal = flight["nominal"]
    tracker = BallTracker(params=nominal.flight, bounce=nominal.bounce, rate_hz=rate)
    last: HitPrediction | None = None
    nees_p, nees_v = [], []
    both = stereo = used = valid_frames = 0
    for k, t in enumerate(times):
        left, right = project_detections(true_rig, truth.p[k], cameras, seed, k)
        points = triangulate(calibrated, left, right, tri)
        both += bool(left and right)
        stereo += bool(points)
        used += tracker.step(t, points) is not None
        est = tracker.estimate()
        if not est.valid:
            continue
        valid_frames += 1
        if est.t != t:
            raise RuntimeError(f"estimate at {est.t} s in the frame at {t} s")
        if t <= t_hit - lead_s:
            x = np.r_[est.p_TB, est.v_TB]
            hp = predict_hit(est.t, x, est.P, est.w_B, tracker.params, tracker.bounce)
            if hp.valid:
                last = hp
        if t >= t_hit - NEES_WINDOW_S:
            e_p, e_v = est.p_TB - truth.p[k], est.v_TB - truth.v[k]
            nees_p.append(float(e_p @ np.linalg.solve(est.P[:3, :3], e_p)))
            nees_v.append(float(e_v @ np.linalg.solve(est.P[3:, 3:], e_v)))
    phys = flight["physics"]
    out = {
        "scenario": flight["scenario"],
        "drag_factor": phys.flight.k_drag / nominal.flight.k_drag,
        "magnus_factor": phys.flight.k_magnus / nominal.flight.k_magnus,
        "surface_z_mm": 1e3 * phys.table.surface_z,
        "table_contacts": flight["table_contacts"],
        "t_hit_s": t_hit,
        "frames": len(times),
        "frames_detected_by_both": both,
        "frames_triangulated": stereo,
        "frames_updating_the_track": used,
        "frames_with_estimate": valid_frames,
        "valid": last is not None,
        "nees_p": nees_p,
        "nees_v": nees_v,
    }
    if last is not None:
        p_h, v_h, w_h = flight["hit"][:3], flight["hit"][3:6], flight["hit"][6:9]
        e_v = v_h / np.linalg.norm(v_h)

        def perp(w: np.ndarray) -> float:
            return float(np.linalg.norm(w - (w @ e_v) * e_v))

        out.update(
            hit_pos_err_mm=1e3 * float(np.linalg.norm(last.p_TB - p_h)),
            hit_vel_err_mps=float(np.linalg.norm(last.v_TB - v_h)),
            hit_time_err_ms=1e3 * (last.t_hit - t_hit),
            lead_s=t_hit - last.t_made,
            spin_perp_err=perp(last.w_B - w_h),
            spin_perp_zero_guess=perp(-w_h),
        )
    return out


# -- figures -------------------------------------------------------------------------------------


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _judge(figures: dict, targets: dict[str, tuple[float | None, float | None]]) -> dict:
    out = {}
    for key, (lo, hi) in targets.items():
        value = figures.get(key)
        met = value is not None and (lo is None or value >= lo) and (hi is None or value <= hi)
        out[key] = {"min": lo, "max": hi, "value": value, "met": bool(met)}
    return out


def summarise(runs: list[dict], targets: dict) -> dict:
    """The figures of one frame rate (module docstring) from its flights."""
    ok = [r for r in runs if r["valid"]]
    nees_p = [x for r in runs for x in r["nees_p"]]
    nees_v = [x for r in runs for x in r["nees_v"]]
    zero = _median(r["spin_perp_zero_guess"] for r in ok)
    spin = _median(r["spin_perp_err"] for r in ok)
    figures = {
        "hit_position_error_mm_median": _median(r["hit_pos_err_mm"] for r in ok),
        "hit_velocity_error_mps_median": _median(r["hit_vel_err_mps"] for r in ok),
        "position_nees_median": _median(nees_p),
        "velocity_nees_median": _median(nees_v),
        "spin_error_vs_zero_guess": spin / zero if spin is not None and zero else None,
        "track_valid_fraction": len(ok) / len(runs) if runs else None,
    }
    frames = sum(r["frames"] for r in runs)
    figures.update(
        flights=len(runs),
        flights_with_hit_prediction=len(ok),
        hit_position_error_mm_p90=float(np.percentile([r["hit_pos_err_mm"] for r in ok], 90))
        if ok
        else None,
        hit_time_error_ms_median_abs=_median(abs(r["hit_time_err_ms"]) for r in ok),
        prediction_lead_s_median=_median(r["lead_s"] for r in ok),
        spin_perp_error_rad_s_median=spin,
        spin_perp_zero_guess_rad_s_median=zero,
        nees_samples=len(nees_p),
        position_nees_mean=float(np.mean(nees_p)) if nees_p else None,
        velocity_nees_mean=float(np.mean(nees_v)) if nees_v else None,
        frames=frames,
        frames_detected_by_both_fraction=sum(r["frames_detected_by_both"] for r in runs) / frames,
        frames_triangulated_fraction=sum(r["frames_triangulated"] for r in runs) / frames,
        frames_updating_the_track_fraction=sum(r["frames_updating_the_track"] for r in runs)
        / frames,
        frames_with_estimate_fraction=sum(r["frames_with_estimate"] for r in runs) / frames,
    )
    per_scenario = {}
    for name in sorted({r["scenario"] for r in runs}):
        rs = [r for r in runs if r["scenario"] == name]
        good = [r for r in rs if r["valid"]]
        per_scenario[name] = {
            "flights": len(rs),
            "track_valid_fraction": len(good) / len(rs),
            "hit_position_error_mm_median": _median(r["hit_pos_err_mm"] for r in good),
            "hit_velocity_error_mps_median": _median(r["hit_vel_err_mps"] for r in good),
        }
    figures["per_scenario"] = per_scenario
    figures["targets"] = _judge(figures, targets)
    figures["targets_met"] = all(t["met"] for t in figures["targets"].values())
    figures["per_flight"] = [
        {k: v for k, v in r.items() if k not in ("nees_p", "nees_v")} for r in runs
    ]
    return figures


def run_realistic(
    *,
    lead_s: float,
    flights: int = 100,
    seed: int = 0,
    rallies_path: Path | None = None,
    pixel_noise_px: float = PIXEL_NOISE_PX,
    log: Callable[[str], None] = print,
) -> dict:
    """The realistic mode (module docstring): ``{"150": {...}, "25": {...}}``.

    ``lead_s`` (s): how long before the hit the prediction scored is made (perception.py's
    ``PREDICTION_LEAD_S``); ``flights`` per frame rate; ``rallies_path``: the recorded rallies
    (``recorded_rallies`` is left out, and the results say so, where the file is absent)."""
    wall = time.time()
    seeds = np.random.SeedSequence(seed).spawn(3)  # rig, flights, pixels
    true_rig = perturbed_rig(default_stereo_rig(*RESOLUTION), np.random.default_rng(seeds[0]))
    log(f"calibrating from {CALIBRATION_VIEWS} rendered board views of the perturbed rig ...")
    calibrated, calibration = calibrate(true_rig, seed)
    log(f"calibration RMS {calibrated.calibration_rms_px:.3f} px")
    scenarios: dict[str, object] = {"serve": make_scenario("serve")}
    if rallies_path is not None and Path(rallies_path).is_file():
        scenarios["recorded_rallies"] = make_scenario("recorded_rallies", path=str(rallies_path))
        rallies_note = f"used: {rallies_path}"
    else:
        rallies_note = f"absent ({rallies_path}): serve only"
        log(f"recorded rallies {rallies_note}")
    truth, counts = draw_flights(scenarios, flights, np.random.default_rng(seeds[1]))
    warm_up()
    cameras = FastCameraConfig(pixel_error_rms_px=pixel_noise_px * math.sqrt(2.0))
    setup = {
        "pixel_noise_px_per_axis": pixel_noise_px,
        "drop_probability": cameras.drop_probability,
        "rig_perturbation": {
            "shift_m_max_per_axis": RIG_SHIFT_M,
            "turn_deg": math.degrees(RIG_TURN_RAD),
            "focal_scale_max": RIG_FOCAL_SCALE,
            "distortion": list(true_rig.left.dist),
        },
        "model_mismatch": {
            "drag_factor_range": list(MODEL_SCALE),
            "magnus_factor_range": list(MODEL_SCALE),
            "surface_offset_m_max": SURFACE_OFFSET_M,
        },
        "recorded_rallies": rallies_note,
        "scenarios": counts,
        "prediction_lead_s": lead_s,
        "nees_window_s": NEES_WINDOW_S,
        "hit_plane_x_m": HIT_PLANE_X,
        "seed": seed,
    }
    result = {}
    pixel_seeds = seeds[2].spawn(len(RATES_HZ))
    for rate, rate_seeds in zip(RATES_HZ, pixel_seeds, strict=True):
        key = f"{rate:g}"
        cal = _at_rate(calibrated, rate)
        # The detector's measured error is the pixel noise drawn here (2-D RMS): what a user
        # measures on their detector and gives the tracker, with the calibration's own RMS.
        tri = TriangulationConfig.for_rig(cal, detector_rms_px=pixel_noise_px * np.sqrt(2.0))
        flight_seeds = [int(s.generate_state(1)[0]) for s in rate_seeds.spawn(len(truth))]
        runs, t0 = [], time.time()
        for i, (flight, s) in enumerate(zip(truth, flight_seeds, strict=True)):
            runs.append(track_flight(flight, true_rig, cal, tri, cameras, s, lead_s))
            if (i + 1) % 10 == 0 or i + 1 == len(truth):
                ok = [r for r in runs if r["valid"]]
                log(
                    f"{key} fps: {i + 1}/{len(truth)} flights, valid {len(ok)}, hit pos median "
                    f"{_median(r['hit_pos_err_mm'] for r in ok) or float('nan'):.1f} mm "
                    f"({time.time() - t0:.0f} s)"
                )
        figures = summarise(runs, TARGETS[key])
        figures = {
            **{k: v for k, v in figures.items() if k != "per_flight"},
            "calibration_rms_px": calibrated.calibration_rms_px,
            "calibration": calibration,
            "tracker_pixel_sigma_px": tri.pixel_sigma,
            "tracker_reprojection_gate_px": tri.max_reprojection_px,
            "setup": setup,
            "per_flight": figures["per_flight"],
        }
        result[key] = figures
    for key in result:
        result[key]["wall_time_s"] = round(time.time() - wall, 1)
    return result
