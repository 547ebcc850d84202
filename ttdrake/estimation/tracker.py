"""Ball tracker: track initiation, gating, the EKF and the spin fit, frame by frame.

Per stereo frame (time t, triangulated candidates):

- no track: a candidate that moves at a ball's speed (``init_speed`` m/s) from a candidate of a
  recent frame starts a tentative track (a resting orange object never does);
- a track: the EKF predicts to t (table bounce included), the candidate with the smallest
  Mahalanobis distance inside the gate updates it, the others are outliers. A tentative track
  is confirmed after ``confirm_updates`` updates and dropped after ``tentative_misses``
  consecutive misses; a confirmed track is dropped after the lost timeout without an update,
  when it leaves the working volume, or if its state stops being finite;
- the spin is refitted from the positions since the last bounce (``spin_fit``); after a bounce
  the spin carried through the bounce model is the prior of the next segment's fit.

``estimate()`` says whether there is an estimate; it never holds NaN. The per-frame numerics
(EKF, ROI windows, spin fit) run in compiled kernels (``ekf_kernels``, ``camera_kernels``,
``spin_kernels``).

Time constants (initiation gap, lost timeout, bounce exclusion) follow the camera rate the
tracker is built for (``rate_hz``, ``TrackerConfig.timing``). Frames from two cameras exposed
at different times (software pairing) go through ``step_stereo``, which brings the earlier
camera's detections to the later time (``stereo_sync``) before triangulating them.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from ttdrake.estimation import camera_kernels as ck
from ttdrake.estimation import flight_kernels as fk
from ttdrake.estimation.camera_model import DEFAULT_RATE_HZ, StereoRig
from ttdrake.estimation.detection import Detection
from ttdrake.estimation.ekf import BallEKF, EkfConfig
from ttdrake.estimation.spin_fit import SpinFitConfig, fit_spin
from ttdrake.estimation.stereo_sync import CameraFrame, StereoSyncConfig, synchronise
from ttdrake.estimation.triangulation import (
    BallPoint,
    TriangulationConfig,
    camera_rows,
    triangulate,
)
from ttdrake.physics.bounce import REALISTIC, BounceModel
from ttdrake.physics.flight import FlightParams


@dataclass(frozen=True)
class TrackerTiming:
    """The tracker's time constants at one camera rate (s); see ``TrackerConfig.timing``."""

    init_max_gap_s: float  # oldest frame paired with the current one at initiation
    lost_timeout_s: float  # without an update, a confirmed track is dropped after this
    bounce_exclusion_s: float  # positions this close after a bounce are not fitted


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings. Each time constant is the longer of a time (``*_s``) and a number of
    camera frame periods (``*_frames``), so that it follows the camera rate the tracker is built
    for: the times hold at 150 fps, the frame counts at low rates (25 fps) where a fixed time
    would be shorter than a frame or two. Counts (``confirm_updates``, ...) are in frames."""

    ekf: EkfConfig = field(default_factory=EkfConfig)
    spin: SpinFitConfig = field(default_factory=SpinFitConfig)
    init_speed: tuple[float, float] = (1.5, 20.0)  # m/s, speeds that can start a track
    init_max_gap_s: float = 0.035  # s, oldest frame paired with the current one at initiation
    init_max_gap_frames: float = 2.5  # frame periods, at least that (a dropped frame bridged)
    confirm_updates: int = 3  # updates before a track is reported
    tentative_misses: int = 2  # consecutive misses that drop a tentative track
    lost_timeout_s: float = 0.10  # s without an update that drop a confirmed track
    lost_timeout_frames: float = 3.5  # frame periods, at least that (3 missed frames survive)
    volume_min: tuple[float, float, float] = (-1.5, -2.0, -0.7)  # m, T
    volume_max: tuple[float, float, float] = (4.5, 2.0, 2.5)  # m, T
    spin_prior_sigma: float = 60.0  # rad/s, prior spread of the spin before any fit
    bounce_spin_sigma: float = 12.0  # rad/s, extra spread of the spin carried through a bounce
    bounce_exclusion_s: float = 0.008  # s, positions this close after a bounce are not fitted
    # frame periods, at least that: 0 as the exclusion is set by the contact (the bounce time's
    # uncertainty, a few ms), not by the frame rate
    bounce_exclusion_frames: float = 0.0
    spin_refit_every: int = 2  # refit the spin every this many new positions

    def timing(self, rate_hz: float) -> TrackerTiming:
        """The time constants (s) for a camera at ``rate_hz`` (Hz)."""
        if not (np.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be finite and > 0 Hz, got {rate_hz!r}")
        period = 1.0 / float(rate_hz)
        return TrackerTiming(
            init_max_gap_s=max(self.init_max_gap_s, self.init_max_gap_frames * period),
            lost_timeout_s=max(self.lost_timeout_s, self.lost_timeout_frames * period),
            bounce_exclusion_s=max(self.bounce_exclusion_s, self.bounce_exclusion_frames * period),
        )


@dataclass(frozen=True)
class BallEstimate:
    """The tracker's output (zeros with valid=False when there is no estimate)."""

    valid: bool = False
    t: float = 0.0  # s
    p_TB: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m
    v_TB: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    w_B: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, in T
    P: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))  # covariance of (p, v)


class BallTracker:
    """Stateful tracker; copy with ``copy.deepcopy`` (done by Drake for abstract state).

    ``rate_hz`` (Hz) is the camera frame rate (``CameraModel.rate_hz``): it sets the time
    constants (``TrackerConfig.timing``)."""

    def __init__(
        self,
        params: FlightParams | None = None,
        bounce: BounceModel = REALISTIC,
        cfg: TrackerConfig | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
    ) -> None:
        self.params = params or FlightParams()
        self.bounce = bounce
        self.cfg = cfg or TrackerConfig()
        self.rate_hz = float(rate_hz)
        self.timing = self.cfg.timing(self.rate_hz)
        # each camera's last frame (``step_stereo``): kept across tracks
        self._frames: tuple[CameraFrame | None, CameraFrame | None] = (None, None)
        self.reset()

    def reset(self) -> None:
        self._roi_out = np.empty((2, 3))  # scratch for predicted_rois
        self.ekf: BallEKF | None = None
        self.confirmed = False
        self.updates = 0
        self.misses = 0
        self.t_last_update = -np.inf
        self.recent: list[tuple[float, list[np.ndarray]]] = []  # for initiation
        # positions of the current flight segment (for the spin fit), first _seg_n rows used
        self._seg_t = np.empty(256)
        self._seg_p = np.empty((256, 3))
        self._seg_n = 0
        self._seg_start = -np.inf
        self._w_prior = np.zeros(3)
        self._w_prior_sigma = self.cfg.spin_prior_sigma
        self._w_prior_sigma_next = self.cfg.spin_prior_sigma

    def __deepcopy__(self, memo):
        new = copy.copy(self)
        new.ekf = copy.deepcopy(self.ekf, memo)
        new.recent = list(self.recent)
        new._seg_t = self._seg_t.copy()
        new._seg_p = self._seg_p.copy()
        new._roi_out = np.empty((2, 3))
        return new

    @property
    def tracking(self) -> bool:
        return self.ekf is not None

    def step(self, t: float, points: list[BallPoint]) -> BallPoint | None:
        """Process one stereo frame at time t (s); returns the candidate used, if any."""
        if self.ekf is None:
            self._try_start(t, points)
            return None
        bounced = self.ekf.predict(t)
        if bounced:
            self._start_segment(self.ekf.last_bounce_t or t, self.ekf.w, after_bounce=True)
        best, best_d2 = None, self.cfg.ekf.gate_chi2
        for pt in points:
            d2 = self.ekf.mahalanobis2(pt.p_TB, pt.cov)
            if d2 < best_d2:
                best, best_d2 = pt, d2
        if best is not None and self.ekf.update(best.p_TB, best.cov):
            self.updates += 1
            self.misses = 0
            self.t_last_update = t
            if self.updates >= self.cfg.confirm_updates:
                self.confirmed = True
            if t >= self._seg_start + self.timing.bounce_exclusion_s:
                self._seg_append(t, best.p_TB)
                if self._seg_n % self.cfg.spin_refit_every == 0:
                    self._refit_spin()
        else:
            best = None
            self.misses += 1
        if self._should_drop(t):
            self.reset()
            self._remember(t, points)
        return best

    def step_stereo(
        self,
        rig: StereoRig,
        t_left: float,
        left: list[Detection],
        t_right: float,
        right: list[Detection],
        tri: TriangulationConfig,
        sync: StereoSyncConfig | None = None,
    ) -> BallPoint | None:
        """Process one pair of frames exposed at t_left and t_right (s; free-running cameras
        paired in software): the earlier camera's detections are moved to the later time
        (``stereo_sync.synchronise``: by a confirmed track's predicted motion, else by their
        image velocity), triangulated, and the point measured at that time."""
        predict = self.predicted_position if self.confirmed else None
        t, dl, dr = synchronise(rig, t_left, left, t_right, right, predict, self._frames, sync)
        self._frames = (
            CameraFrame(float(t_left), np.array([(d.u, d.v) for d in left]).reshape(-1, 2)),
            CameraFrame(float(t_right), np.array([(d.u, d.v) for d in right]).reshape(-1, 2)),
        )
        return self.step(t, triangulate(rig, dl, dr, tri))

    def predicted_position(self, t: float) -> np.ndarray | None:
        """The track's ball position p_TB (m) predicted to time t (s), table bounce included
        (backwards without one), or None without a track."""
        ekf = self.ekf
        if ekf is None:
            return None
        x, w = ekf.x, ekf.w
        dt = float(t) - ekf.t
        if dt >= 0.0:
            out = np.empty(9)
            fk.step_with_bounce(
                x[0], x[1], x[2], x[3], x[4], x[5], w[0], w[1], w[2], dt, ekf._m, out
            )
            return out[:3]
        q = fk.rk4(x[0], x[1], x[2], x[3], x[4], x[5], w[0], w[1], w[2], dt, ekf._m)
        return np.array(q[:3])

    def estimate(self) -> BallEstimate:
        ekf = self.ekf
        if ekf is None or not self.confirmed:
            return BallEstimate()
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))):
            return BallEstimate()
        w = ekf.w if np.all(np.isfinite(ekf.w)) else np.zeros(3)
        return BallEstimate(True, ekf.t, ekf.x[:3].copy(), ekf.x[3:].copy(), w.copy(), ekf.P.copy())

    def predicted_rois(
        self, rig: StereoRig, t_next: float
    ) -> list[tuple[float, float, float]] | None:
        """(u, v, half) search window per camera for the frame at t_next, or None to search the
        whole images (no track)."""
        if self.ekf is None:
            return None
        ekf = self.ekf
        dt = max(float(t_next) - ekf.t, 0.0)
        rows = camera_rows(rig)
        widths = np.array([float(cam.width) for cam in rig.cameras])
        out = self._roi_out
        if not ck.roi_windows(ekf.x, ekf.w, ekf.P, dt, ekf._m, rows, widths, out):
            return None
        return [(float(out[c, 0]), float(out[c, 1]), float(out[c, 2])) for c in range(2)]

    # -- internals ---------------------------------------------------------------------------

    def _should_drop(self, t: float) -> bool:
        ekf = self.ekf
        assert ekf is not None
        if not (np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.P))):
            return True
        p = ekf.x[:3]
        if np.any(p < self.cfg.volume_min) or np.any(p > self.cfg.volume_max):
            return True
        if not self.confirmed:
            return self.misses >= self.cfg.tentative_misses
        return t - self.t_last_update > self.timing.lost_timeout_s

    def _remember(self, t: float, points: list[BallPoint]) -> None:
        self.recent = [(tr, ps) for tr, ps in self.recent if t - tr <= self.timing.init_max_gap_s]
        self.recent.append((t, [pt.p_TB for pt in points]))

    def _try_start(self, t: float, points: list[BallPoint]) -> None:
        best = None
        lo, hi = self.cfg.init_speed
        for tr, ps in self.recent:
            dt = t - tr
            if dt <= 0.0 or dt > self.timing.init_max_gap_s:
                continue
            for q in ps:
                for pt in points:
                    vel = (pt.p_TB - q) / dt
                    speed = float(np.linalg.norm(vel))
                    if lo <= speed <= hi and (best is None or dt < best[0]):
                        best = (dt, pt, vel)
        self._remember(t, points)
        if best is None:
            return
        dt, pt, vel = best
        self.ekf = BallEKF(self.params, self.bounce, self.cfg.ekf)
        self.ekf.initialize(t, pt.p_TB, vel, pt.cov)
        # velocity from two noisy points: std about sqrt(2) sigma_p / dt
        sig_v = np.sqrt(2.0 * np.max(np.diag(pt.cov))) / dt + 0.3
        self.ekf.P[3:, 3:] = np.eye(3) * max(sig_v, self.cfg.ekf.init_velocity_sigma) ** 2
        self.confirmed = False
        self.updates = 1
        self.misses = 0
        self.t_last_update = t
        self.recent = []
        self._start_segment(t, np.zeros(3), after_bounce=False)
        self._seg_append(t, pt.p_TB)

    def _start_segment(self, t0: float, w_prior: np.ndarray, after_bounce: bool) -> None:
        self._seg_n = 0
        self._seg_start = t0
        self._w_prior = np.asarray(w_prior, float).copy()
        if after_bounce:
            self._w_prior_sigma = min(
                self._w_prior_sigma_next + self.cfg.bounce_spin_sigma, self.cfg.spin_prior_sigma
            )
        else:
            self._w_prior_sigma = self.cfg.spin_prior_sigma

    def _seg_append(self, t: float, p: np.ndarray) -> None:
        n = self._seg_n
        if n == len(self._seg_t):
            self._seg_t = np.concatenate([self._seg_t, np.empty(n)])
            self._seg_p = np.concatenate([self._seg_p, np.empty((n, 3))])
        self._seg_t[n] = t
        self._seg_p[n] = p
        self._seg_n = n + 1

    def _refit_spin(self) -> None:
        assert self.ekf is not None
        n = self._seg_n
        fit = fit_spin(
            self._seg_t[:n],
            self._seg_p[:n],
            self.params,
            self.cfg.spin,
            w_prior=self._w_prior,
            prior_sigma=self._w_prior_sigma,
        )
        if fit is not None and np.all(np.isfinite(fit.w)):
            self.ekf.set_spin(fit.w, fit.cov_w)  # the model noise follows the fit's uncertainty
            # what a bounce carries over: this segment's fit uncertainty
            self._w_prior_sigma_next = float(
                np.sqrt(max(np.max(np.linalg.eigvalsh(fit.cov_w)), 0.0))
            )
