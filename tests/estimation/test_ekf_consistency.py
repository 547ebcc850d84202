"""The EKF's uncertainty on spinning flights: with the spin unknown its process noise covers the
Magnus acceleration and the spin's share of the bounce, so that its gate keeps noise-free
measurements and its position NEES is chi-square-like with the detector's pixel noise; the
former fixed 0.15 m/s^2 (``EkfConfig(spin_sigma=0)``) rejects good measurements after a bounce
and is overconfident there.

Flights: ``sample_incoming`` (drag, Magnus, the realistic bounce) with spins up to 120 rad/s
(the recorded rallies' 99th percentile is 145 rad/s), and flights from the recorded rallies'
states (skipped where the data are absent, a failure under CI). Measurements: the flight's
projections into the simulation's default cameras (640 x 512 px) or, for the noise-free gate
checks, the cameras' full 1280 x 1024 px (the tightest measurement covariance), with or without
the detector's pixel noise, triangulated as in the perception chain. The EKF is driven as the
tracker drives it: started from two consecutive points, gated, updated, restarted after 0.1 s
without an update; with ``spin`` the spin is refitted from the positions since the last bounce
and handed to the EKF with its covariance.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from ttdrake.estimation.camera_model import StereoRig, default_stereo_rig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.ekf import BallEKF, EkfConfig
from ttdrake.estimation.spin_fit import SPIN_PRIOR_SIGMA, SpinFitConfig, fit_spin
from ttdrake.estimation.triangulation import DETECTOR_ERROR_RMS_PX, TriangulationConfig, triangulate
from ttdrake.physics.bounce import REALISTIC
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.flight import FlightParams
from ttdrake.scenarios.incoming import BallTrajectory, fly_incoming, sample_incoming
from ttdrake.scenarios.recorded import RecordedConfig, RecordedRallies

RIG = default_stereo_rig(640, 512)  # the simulation's default cameras
RIG_FULL = default_stereo_rig()  # the cameras' full 1280 x 1024 px: the tightest measurements
PARAMS = FlightParams()
WORLD = PhysicsConfig(flight=PARAMS, bounce=REALISTIC)  # the flights' world
TRI = TriangulationConfig()  # the detector's measured error on the exact rig
OLD = EkfConfig(spin_sigma=0.0)  # the former process noise: 0.15 m/s^2 and 0.08 m/s only
NEW = EkfConfig()
DETECTOR_SIGMA_PX = DETECTOR_ERROR_RMS_PX / math.sqrt(2.0)  # px per axis
CHI2_3_99 = 11.345  # 99 % quantile of chi-square with 3 degrees of freedom
NEES_BAND = (1.18, 4.73)  # median of chi-square(3) is 2.37: half to twice that
LOST_FRAMES = 15  # 0.1 s at 150 fps without an update: the track is restarted
CONFIRM = 3  # updates before frames are counted (the tracker's confirmation)


@dataclass
class FrameLog:
    """Per frame from a flight's first confirmed track on: whether the frame's measurement was
    lost (rejected by the gate, or no confirmed track: dropped and restarting), its phase, and
    the prior NEES of a confirmed track (NaN without one); and the tracks dropped."""

    rejected: list[bool] = field(default_factory=list)
    post_bounce: list[bool] = field(default_factory=list)
    nees_p: list[float] = field(default_factory=list)  # position, 3 dof
    nees_v: list[float] = field(default_factory=list)  # velocity, 3 dof
    drops: int = 0

    def extend(self, other: FrameLog) -> None:
        for name in ("rejected", "post_bounce", "nees_p", "nees_v"):
            getattr(self, name).extend(getattr(other, name))
        self.drops += other.drops

    def arrays(self) -> tuple[np.ndarray, ...]:
        return tuple(
            np.asarray(getattr(self, k)) for k in ("rejected", "post_bounce", "nees_p", "nees_v")
        )


def _points(rig: StereoRig, p_TB: np.ndarray, sigma_px: float, rng: np.random.Generator):
    dets = []
    for cam in rig.cameras:
        uv = cam.project(p_TB) + (rng.normal(0.0, sigma_px, 2) if sigma_px > 0.0 else 0.0)
        dets.append([Detection(float(uv[0]), float(uv[1]), 40.0, 3.5)])
    return triangulate(rig, dets[0], dets[1], TRI)


class _SpinSegment:
    """The tracker's spin fit: positions since the last bounce, refitted every 2 positions;
    after a bounce the spin carried through it is the prior (its spread the last fit's plus
    12 rad/s, at most the prior's)."""

    def __init__(self, cfg: SpinFitConfig, share_cov: bool) -> None:
        self.cfg, self.share_cov = cfg, share_cov
        self.t: list[float] = []
        self.p: list[np.ndarray] = []
        self.prior, self.prior_sigma, self.sigma_next = np.zeros(3), SPIN_PRIOR_SIGMA, None

    def bounced(self, ekf: BallEKF) -> None:
        self.t, self.p = [], []
        self.prior = ekf.w.copy()
        if self.sigma_next is not None:
            self.prior_sigma = min(self.sigma_next + 12.0, SPIN_PRIOR_SIGMA)

    def add(self, ekf: BallEKF, t: float, p: np.ndarray) -> None:
        if ekf.last_bounce_t is not None and t < ekf.last_bounce_t + 0.008:
            return
        self.t.append(t)
        self.p.append(p)
        if len(self.t) % 2:
            return
        fit = fit_spin(
            np.array(self.t), np.array(self.p), PARAMS, self.cfg, self.prior, self.prior_sigma
        )
        if fit is None:
            return
        if self.share_cov:
            ekf.set_spin(fit.w, fit.cov_w)
        else:  # the former hand-over: the spin only
            ekf.w = fit.w.copy()
        self.sigma_next = float(np.sqrt(max(np.linalg.eigvalsh(fit.cov_w).max(), 0.0)))


def track(
    traj: BallTrajectory,
    cfg: EkfConfig,
    sigma_px: float,
    rng: np.random.Generator,
    spin: SpinFitConfig | None = None,
    rig: StereoRig = RIG,
) -> FrameLog:
    """Run the EKF over one flight at 150 fps (see the module docstring)."""
    log = FrameLog()
    ekf, last, updates, misses, seg, started = None, None, 0, 0, None, False
    for t in np.arange(rng.uniform(0.0, 1.0 / 150.0), traj.t_hit, 1.0 / 150.0):
        p, v, _ = traj.state(t)
        pts = _points(rig, p, sigma_px, rng)
        confirmed = ekf is not None and updates >= CONFIRM
        if started and not confirmed:
            log.rejected.append(True)
            log.post_bounce.append(bool(t > traj.t_bounce))
            log.nees_p.append(math.nan)
            log.nees_v.append(math.nan)
        if ekf is None:
            if pts and last is not None:
                (t0, q0), pt = last, pts[0]
                ekf = BallEKF(PARAMS, REALISTIC, cfg)
                ekf.initialize(t, pt.p_TB, (pt.p_TB - q0) / (t - t0), pt.cov)
                sig_v = math.sqrt(2.0 * np.max(np.diag(pt.cov))) / (t - t0) + 0.3
                ekf.P[3:, 3:] = np.eye(3) * max(sig_v, cfg.init_velocity_sigma) ** 2
                updates, misses = 1, 0
                seg = _SpinSegment(spin, cfg.spin_sigma > 0.0) if spin is not None else None
            last = (t, pts[0].p_TB) if pts else None
            continue
        if ekf.predict(t) and seg is not None:
            seg.bounced(ekf)
        d2 = [ekf.mahalanobis2(pt.p_TB, pt.cov) for pt in pts]
        best = int(np.argmin(d2)) if d2 else -1
        accepted = best >= 0 and d2[best] < cfg.gate_chi2
        if confirmed:
            started = True
            e = np.r_[p, v] - ekf.x
            log.rejected.append(not accepted)
            log.post_bounce.append(bool(t > traj.t_bounce))
            log.nees_p.append(float(e[:3] @ np.linalg.solve(ekf.P[:3, :3], e[:3])))
            log.nees_v.append(float(e[3:] @ np.linalg.solve(ekf.P[3:, 3:], e[3:])))
        if accepted and ekf.update(pts[best].p_TB, pts[best].cov):
            updates, misses = updates + 1, 0
            if seg is not None:
                seg.add(ekf, t, pts[best].p_TB)
        else:
            misses += 1
            if misses >= LOST_FRAMES:
                ekf, last = None, None
                log.drops += 1
    return log


@functools.lru_cache(maxsize=4)
def simulated_flights(n: int, seed: int) -> tuple[BallTrajectory, ...]:
    rng = np.random.default_rng(seed)
    return tuple(sample_incoming(rng, WORLD, max_spin=120.0) for _ in range(n))


@functools.lru_cache(maxsize=4)
def recorded_flights(path: str, n: int, seed: int) -> tuple[BallTrajectory, ...]:
    """Flights from n recorded states that reach the hitting plane legally, with one bounce."""
    pool = RecordedRallies(RecordedConfig(path=path), physics=PhysicsConfig.named("realistic"))
    starts = pool.pool_record
    rng = np.random.default_rng(seed)
    out = []
    for s in starts[rng.choice(len(starts), 2 * n, replace=False)]:
        traj = fly_incoming(s, WORLD)
        if np.isfinite(traj.t_hit) and np.isfinite(traj.t_bounce):
            out.append(traj)
        if len(out) == n:
            break
    return tuple(out)


def run_all(flights, cfg: EkfConfig, sigma_px: float, seed: int, spin=None, rig=RIG) -> FrameLog:
    rng = np.random.default_rng(seed)
    log = FrameLog()
    for traj in flights:
        log.extend(track(traj, cfg, sigma_px, rng, spin, rig))
    return log


def _check_gate(flights) -> None:
    """Noise-free measurements on the full-resolution cameras, the spin unknown: the former
    process noise loses good frames after the bounce (rejected, then the track dropped and
    restarted); the spin's share keeps them. Measured here (30 flights each): before 4.3 and
    4.5 % of the post-bounce frames and 4 and 3 dropped tracks (other seeds: 1 to 5 %, 1 to 4),
    after none."""
    old, new = (run_all(flights, cfg, 0.0, seed=1, rig=RIG_FULL) for cfg in (OLD, NEW))
    lost, post, _, _ = old.arrays()
    assert lost[post].mean() > 0.025 and old.drops >= 2
    lost, post, _, _ = new.arrays()
    assert lost.mean() < 0.02 and lost[post].mean() < 0.02 and new.drops == 0


def _check_nees(log: FrameLog) -> None:
    """The prior position NEES, before and after the bounce: median within half and twice
    chi-square(3)'s (2.37), and at most 2.5 % of frames above its 99 % quantile."""
    _, post, nees_p, _ = log.arrays()
    ok = np.isfinite(nees_p)
    for sel in (post & ok, ~post & ok):
        assert NEES_BAND[0] < np.median(nees_p[sel]) < NEES_BAND[1]
        assert np.mean(nees_p[sel] > CHI2_3_99) < 0.025


def _post_bounce_tail(log: FrameLog) -> float:
    _, post, nees_p, _ = log.arrays()
    sel = post & np.isfinite(nees_p)
    return float(np.mean(nees_p[sel] > CHI2_3_99))


def test_gate_keeps_noise_free_measurements_with_spin_unknown():
    _check_gate(simulated_flights(30, seed=3))


def test_gate_keeps_noise_free_measurements_on_recorded_flights(rallies_path):
    _check_gate(recorded_flights(str(rallies_path), 30, seed=5))


def test_position_nees_with_detector_noise_and_spin_unknown():
    """The detector's pixel noise (0.32 px per axis), the spin unknown: consistent after the
    change; before it, 4 % of the post-bounce frames lay beyond the 99 % quantile."""
    flights = simulated_flights(30, seed=3)
    _check_nees(run_all(flights, NEW, DETECTOR_SIGMA_PX, seed=6))
    assert _post_bounce_tail(run_all(flights, OLD, DETECTOR_SIGMA_PX, seed=6)) > 0.03


def test_position_nees_on_recorded_flights(rallies_path):
    """On recorded flights the old noise fails the same check after the bounce: more than the
    2.5 % of frames beyond the 99 % quantile that ``_check_nees`` allows (2.7 %, against 0.4 %
    with the new; 3 % or more before an estimate just below the ball radius bounced at once)."""
    flights = recorded_flights(str(rallies_path), 30, seed=5)
    _check_nees(run_all(flights, NEW, DETECTOR_SIGMA_PX, seed=6))
    assert _post_bounce_tail(run_all(flights, OLD, DETECTOR_SIGMA_PX, seed=6)) > 0.025


def test_position_nees_with_detector_noise_and_spin_fit():
    """With the spin fitted as the tracker fits it and handed over with its covariance."""
    flights = simulated_flights(30, seed=3)
    _check_nees(run_all(flights, NEW, DETECTOR_SIGMA_PX, seed=8, spin=SpinFitConfig()))


@pytest.mark.parametrize("cfg", [OLD, NEW])
def test_process_noise_is_the_magnus_share_of_the_spin_covariance(cfg):
    """Qa = accel_sigma^2 I + k_M^2 [v]x W [v]x^T: nothing along the velocity beyond the base,
    k_M |v| sigma_w across it; at a contact the horizontal velocity gets k/(1+k) r sigma_w."""
    ekf = BallEKF(PARAMS, REALISTIC, cfg)
    ekf.initialize(0.0, np.array([1.0, 0.0, 0.3]), np.array([-6.0, 0.0, 0.0]), np.eye(3) * 1e-6)
    Qa, Qb = ekf.process_noise()
    base, s_w = cfg.accel_sigma**2, cfg.spin_sigma
    across = base + (PARAMS.k_magnus * 6.0 * s_w) ** 2  # m^2/s^3, about 0.42 at 60 rad/s
    np.testing.assert_allclose(Qa, np.diag([base, across, across]), rtol=1e-12, atol=1e-15)
    roll = 0.4 * 0.02 * s_w  # k = 2/3, r = 20 mm: 0.48 m/s at 60 rad/s
    np.testing.assert_allclose(
        np.diag(Qb), np.array([1.0, 1.0, 0.0]) * roll**2 + cfg.bounce_velocity_sigma**2, rtol=1e-9
    )
    ekf.set_spin(np.zeros(3), np.zeros((3, 3)))  # a known spin: back to the base noise
    Qa, _ = ekf.process_noise()
    np.testing.assert_allclose(Qa, np.eye(3) * base, rtol=0, atol=1e-15)
