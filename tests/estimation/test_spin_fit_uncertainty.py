"""The spin fit's uncertainty: reweighted by its residual, its covariance covers the noise and the
model error it meets (the spin NEES is chi-square-like where the fixed position noise made it
several times too large), and with the prior it is not worse than assuming no spin where the
data cannot tell (a short window, noisy positions), where the unweighted fit took the noise for
spin and was worse than that guess.

Flights: the opponent's topspin drives of the play scenarios (``DriveLaunch``: topspin 20 to
90 rad/s, side spin up to 40 rad/s) flown with drag and Magnus (``fly_incoming``) until the
bounce, and the recorded rallies' states (skipped where the data are absent, a failure under CI).
Positions at 150 fps with Gaussian noise per axis; errors are of the spin component across the
velocity (the only one that acts on the flight).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from references import fit_spin_reference

from ttdrake.estimation.spin_fit import SpinFitConfig, fit_spin, residual_chi2_per_dof
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.scenarios.incoming import BallTrajectory, fly_incoming
from ttdrake.scenarios.play import DriveLaunch
from ttdrake.scenarios.recorded import RecordedConfig, RecordedRallies

PARAMS = FlightParams()
WORLD = PhysicsConfig(flight=PARAMS, bounce=REALISTIC)  # the flights' world
OLD = SpinFitConfig(noise_from_residuals=False)  # the former fit: position noise fixed at 2 mm
NEW = SpinFitConfig()
NEES_BAND = (1.18, 4.73)  # median of chi-square(3) is 2.37: half to twice that


@functools.lru_cache(maxsize=4)
def drive_flights(n: int, seed: int) -> tuple[BallTrajectory, ...]:
    starts = DriveLaunch().draw(np.random.default_rng(seed), np.zeros(n))
    return tuple(fly_incoming(s, WORLD, t_max=0.4) for s in starts)


@functools.lru_cache(maxsize=2)
def recorded_flights(path: str, n: int, seed: int) -> tuple[BallTrajectory, ...]:
    pool = RecordedRallies(RecordedConfig(path=path), physics=PhysicsConfig.named("realistic"))
    starts = pool.pool_record
    pick = starts[np.random.default_rng(seed).choice(len(starts), n, replace=False)]
    return tuple(fly_incoming(s, WORLD, t_max=0.4) for s in pick)


def _window(traj: BallTrajectory, n_points: int) -> np.ndarray:
    """Frame times (s) from the flight's start, before its first contact, at most n_points."""
    t_c = traj.t_first_contact  # a drive may clip the net before it bounces
    t_end = t_c - 0.005 if np.isfinite(t_c) else traj.t[-1]
    t = np.arange(n_points) / 150.0
    return t[t <= t_end]  # a flight without contact: up to its end, 0.4 s, included


def fit_errors(flights, cfg, noise_m, n_points, seed, truth_params=None):
    """Per flight: the fit's and the zero guess's error across the velocity (rad/s), the spin
    NEES (3 dof) and the fit's noise scale. ``truth_params``: the flights' own physics (model
    error where they differ from the fit's)."""
    rng = np.random.default_rng(seed)
    out = []
    for traj in flights:
        if truth_params is not None:
            traj = fly_incoming(
                traj.start, PhysicsConfig(flight=truth_params, bounce=REALISTIC), t_max=0.4
            )
        t = _window(traj, n_points)
        y = np.array([traj.state(s)[0] for s in t]) + rng.normal(0.0, noise_m, (len(t), 3))
        fit = fit_spin(t, y, PARAMS, cfg)
        assert fit is not None
        w = traj.w[0]
        u = traj.v[0] / np.linalg.norm(traj.v[0])
        e = fit.w - w
        out.append(
            (
                np.linalg.norm(e - (e @ u) * u),
                np.linalg.norm(w - (w @ u) * u),
                float(e @ np.linalg.solve(fit.cov_w, e)),
                fit.noise_scale,
            )
        )
    return np.array(out)


def _rms_ratio(errors: np.ndarray) -> float:
    """RMS error of the fit over that of assuming no spin."""
    return float(np.sqrt(np.mean(errors[:, 0] ** 2) / np.mean(errors[:, 1] ** 2)))


@pytest.mark.parametrize("noise_m", [0.005, 0.010])
def test_fit_not_worse_than_no_spin_where_data_cannot_tell(noise_m):
    """100 ms of positions with 5 or 10 mm noise (the triangulation of a 2 px detector at the
    far end): measured, the former fit's error was 1.6 and 3.0 times that of assuming no spin;
    reweighted, the prior holds it at the guess's (0.97, 0.99; recorded flights: 1.55 and
    1.00)."""
    flights = drive_flights(40, seed=0)
    old = fit_errors(flights, OLD, noise_m, 15, seed=1)
    new = fit_errors(flights, NEW, noise_m, 15, seed=1)
    assert _rms_ratio(old) > 1.3
    assert _rms_ratio(new) < 1.01  # not worse (sampling: 1 %)
    assert np.all(new[:, 3] > 1.5)  # the residual said the positions were noisier than 2 mm


def test_fit_still_measures_spin_where_data_can_tell():
    """400 ms of positions with 1.5 mm noise: the residual is within the assumed noise, nothing
    is reweighted, and the fit recovers the spin (a tenth of the no-spin error)."""
    new = fit_errors(drive_flights(40, seed=0), NEW, 0.0015, 90, seed=2)
    assert np.all(new[:, 3] == 1.0)
    assert _rms_ratio(new) < 0.2


def test_spin_covariance_covers_the_noise():
    """400 ms with 5 mm noise: the fixed 2 mm made the covariance several times too small (spin
    NEES median 11.8); reweighted it is chi-square-like."""
    flights = drive_flights(40, seed=0)
    old = fit_errors(flights, OLD, 0.005, 90, seed=3)
    new = fit_errors(flights, NEW, 0.005, 90, seed=3)
    assert np.median(old[:, 2]) > 2.0 * NEES_BAND[1]
    assert NEES_BAND[0] < np.median(new[:, 2]) < NEES_BAND[1]
    assert _rms_ratio(new) <= _rms_ratio(old) + 0.02


def test_residual_detects_drag_model_error():
    """Near noise-free positions of flights with 30 % more drag than the fit's model: the
    residual exceeds the assumed noise (the scale goes to about 1.8), the covariance widens and
    still covers the spin's error, which stays small (drag acts along the velocity, where the
    Magnus term cannot take it up). An error of the Magnus coefficient is not detectable this
    way: the fit explains it exactly with a scaled spin."""
    truth = FlightParams(k_drag=1.3 * PARAMS.k_drag)
    new = fit_errors(drive_flights(40, seed=0), NEW, 1e-4, 90, seed=4, truth_params=truth)
    assert np.median(new[:, 3]) > 1.5
    assert np.median(new[:, 2]) < NEES_BAND[1]
    assert _rms_ratio(new) < 0.2


def test_recorded_flights_fit_not_worse_than_no_spin(rallies_path):
    flights = recorded_flights(str(rallies_path), 40, seed=6)
    old = fit_errors(flights, OLD, 0.005, 15, seed=7)
    new = fit_errors(flights, NEW, 0.005, 15, seed=7)
    assert _rms_ratio(old) > 1.2
    assert _rms_ratio(new) < 1.01  # not worse (sampling: 1 %)


def test_reweighted_fit_kernel_matches_reference():
    traj = drive_flights(40, seed=0)[0]
    rng = np.random.default_rng(8)
    t = _window(traj, 40)
    y = np.array([traj.state(s)[0] for s in t]) + rng.normal(0.0, 0.006, (len(t), 3))
    a = fit_spin(t, y, PARAMS, NEW, w_prior=np.array([0.0, -30.0, 0.0]), prior_sigma=40.0)
    b = fit_spin_reference(t, y, PARAMS, NEW, w_prior=np.array([0.0, -30.0, 0.0]), prior_sigma=40.0)
    assert a.noise_scale > 2.0
    assert a.noise_scale == pytest.approx(b.noise_scale, rel=1e-9)
    np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-7)
    np.testing.assert_allclose(a.cov_w, b.cov_w, rtol=1e-7)
    assert a.rms_m == pytest.approx(b.rms_m, rel=1e-7)
    # the scale is the residual's: chi-square per degree of freedom with the 2 mm noise
    unweighted = fit_spin(t, y, PARAMS, OLD, w_prior=np.array([0.0, -30.0, 0.0]), prior_sigma=40.0)
    c = residual_chi2_per_dof(unweighted.rms_m, len(t), NEW.position_sigma)
    assert a.noise_scale == pytest.approx(np.sqrt(c), rel=1e-12)
