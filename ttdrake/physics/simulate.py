"""Batched free flight in the scene (table, net, floor, optionally a racket) and flight to a plane.

These wrap the compiled engine for N balls at once. ``advance`` is the one-period update the
BallFlight system calls; ``trajectories`` strings such periods together; ``fly_to_plane``
carries incoming balls (a serve, a ball machine's shot) through their bounces to a plane such as
the hitting plane. ``sample_flight`` is one ball's reference flight sampled at given times, with
the contacts chosen and the table's real geometry (its surface height, whether a net is up).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, replace

import numpy as np

from ttdrake.physics import engine
from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.validate import as_batch, check_outside_table

#: fewer balls than this fly in the calling thread (``engine.scene_serial``), not the thread pool
SERIAL_BELOW = 16


def _racket_row(p_TR: np.ndarray, R_TR: np.ndarray, v_TR: np.ndarray) -> np.ndarray:
    return np.concatenate([p_TR, v_TR, R_TR[:, 1], R_TR[:, 2]])


def advance(
    state: np.ndarray,
    duration: float,
    config: PhysicsConfig,
    racket: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    prm: np.ndarray | None = None,
) -> tuple[np.ndarray, int, int]:
    """Advance one ball (9,) by ``duration`` with table, net, floor and racket contacts.

    ``racket`` is (p_TR, R_TR, v_TR) at the start of the period; the blade moves at v_TR over the
    period. ``prm`` is ``config.param_vector()`` when the caller keeps it (a per-step caller).
    Returns (new state, status, contacts), status one of engine.STATUS_* (STATUS_REST: the
    ball came to rest on a surface; its velocity is then zero).
    """
    prm = config.param_vector() if prm is None else prm
    s = np.array(state, dtype=float)
    if racket is None:
        rk = np.zeros(engine.RACKET_COLS)
        ev = engine.scene_events(prm, False, np.zeros(3), rk)
    else:
        p_TR, R_TR, v_TR = (np.asarray(x, dtype=float) for x in racket)
        rk = _racket_row(p_TR, R_TR, v_TR)
        ev = engine.scene_events(prm, True, np.ascontiguousarray(R_TR[:, 0]), rk)
    rec = np.full((ev.shape[0], 4), np.nan)
    out = np.zeros(engine.OUT_COLS)
    status = engine.fly(s, float(duration), config.step, prm, ev, rk, rec, out)
    return s, int(status), int(out[3])


def trajectories(
    states: np.ndarray, duration: float, sample_period: float, config: PhysicsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Sampled scene flights of N balls (no racket): times (M,) and states (M, N, 9).

    Each sample period is one engine call, as the BallFlight system's discrete update is, so a
    ball that comes to rest stays at rest.
    """
    states = as_batch("ball state", states, 9)
    check_outside_table("ball position", states[:, :3], config.table, config.ball_radius)
    if not (np.isfinite(sample_period) and sample_period > 0.0):
        raise ValueError(f"sample_period must be > 0, got {sample_period!r}")
    prm = config.param_vector()
    ev = engine.scene_events(prm, False, np.zeros(3), np.zeros(engine.RACKET_COLS))
    n = states.shape[0]
    m = int(round(duration / sample_period))
    out = np.empty((m + 1, n, 9))
    out[0] = states
    cur = states.copy()
    resting = np.zeros(n, dtype=bool)
    statuses = np.empty(n, dtype=np.int64)
    outs = np.zeros((n, engine.OUT_COLS))
    batch = engine.scene_serial if n < SERIAL_BELOW else engine.scene_batch
    for i in range(1, m + 1):
        live = np.flatnonzero(~resting)
        if live.size:
            sub = np.ascontiguousarray(cur[live])
            batch(
                sub, sample_period, config.step, prm, ev, statuses[: live.size], outs[: live.size]
            )
            cur[live] = sub
            resting[live] |= statuses[: live.size] == engine.STATUS_REST
        out[i] = cur
    return np.arange(m + 1) * sample_period, out


@dataclass(frozen=True)
class PlaneArrival:
    """Balls carried to a plane (arrays of length N)."""

    state: np.ndarray  # (N, 9) ball state when its centre reaches the plane
    time: np.ndarray  # s from the launch (NaN where it never arrived)
    arrived: np.ndarray  # bool
    table_bounces: np.ndarray  # int, table contacts on the way
    first_bounce: np.ndarray  # (N, 3) first table contact point (NaN without one)
    touched_net: np.ndarray  # bool


def fly_to_plane(
    states: np.ndarray,
    plane_x: float,
    config: PhysicsConfig,
    t_max: float = 3.0,
) -> PlaneArrival:
    """Fly N balls through the scene until their centre crosses x_T = plane_x (from either side).

    Table, net and floor bounces happen on the way. A ball that is trapped, comes to rest or has
    not arrived after ``t_max`` seconds is reported with arrived = False.
    """
    states = as_batch("ball state", states, 9)
    check_outside_table("ball position", states[:, :3], config.table, config.ball_radius)
    prm = config.param_vector()
    base = engine.scene_events(prm, False, np.zeros(3), np.zeros(engine.RACKET_COLS))
    n = states.shape[0]
    ev = np.empty((base.shape[0] + 1, engine.EV_COLS))
    ev[:-1] = base
    sides = np.sign(states[:, 0] - plane_x)
    if (sides == 0).any():
        raise ValueError("a ball starts on the target plane; move it off the plane")
    cur = states.copy()
    rec_all = np.full((n, ev.shape[0], 4), np.nan)
    outs = np.zeros((n, engine.OUT_COLS))
    statuses = np.empty(n, dtype=np.int64)
    k_plane = ev.shape[0] - 1
    for side in (-1.0, 1.0):
        idx = np.flatnonzero(sides == side)
        if idx.size == 0:
            continue
        # g = side * (x - plane_x) > 0 on the starting side.
        engine.set_event(
            ev, k_plane, side, 0.0, 0.0, side * plane_x, 0.0, engine.KIND_MARK, engine.FLAG_TERMINAL
        )
        sub = np.ascontiguousarray(cur[idx])
        rec = np.ascontiguousarray(rec_all[idx])
        o = np.zeros((idx.size, engine.OUT_COLS))
        stt = np.empty(idx.size, dtype=np.int64)
        engine.plane_batch(sub, t_max, config.step, prm, ev, rec, o, stt)
        cur[idx], rec_all[idx], outs[idx], statuses[idx] = sub, rec, o, stt
    arrived = statuses == k_plane
    net_touch = ~np.isnan(rec_all[:, 2, 0]) | ~np.isnan(rec_all[:, 3, 0])
    return PlaneArrival(
        state=cur,
        time=np.where(arrived, outs[:, 0], np.nan),
        arrived=arrived,
        table_bounces=outs[:, 4].astype(np.int64),
        first_bounce=rec_all[:, 0, 1:4],
        touched_net=net_touch,
    )


#: the contacts ``sample_flight`` can model
CONTACT_KINDS = ("table", "net", "floor")


@dataclass(frozen=True)
class SampledFlight:
    """One ball's flight at the requested times, and every contact on the way (frame T)."""

    t: np.ndarray  # (M,) s, the sample times
    state: np.ndarray  # (M, 9) p_TB (m), v_TB (m/s), w_B (rad/s) at each sample time
    contact_t: np.ndarray  # (K,) s, contact times in order
    contact_p: np.ndarray  # (K, 3) m, ball centre at each contact
    contact_kind: tuple[str, ...]  # "table", "net" or "floor" per contact
    rest_t: float  # s, when the ball came to rest on the table or floor (NaN if it did not)

    @property
    def p(self) -> np.ndarray:
        return self.state[:, :3]

    @property
    def v(self) -> np.ndarray:
        return self.state[:, 3:6]

    @property
    def w(self) -> np.ndarray:
        return self.state[:, 6:9]

    def contacts_of(self, kind: str) -> np.ndarray:
        """Times (s) of the contacts of one kind."""
        return self.contact_t[[k == kind for k in self.contact_kind]]


def _flight_events(prm: np.ndarray, contacts: Collection[str], net_mounted: bool):
    """Event rows (engine layout, all terminal so each contact ends a call) and their kinds."""
    r = prm[engine.P_R]
    rows, kinds = [], []
    if "table" in contacts:
        rows.append((0.0, 0.0, 1.0, r, engine.KIND_TABLE))
        kinds.append("table")
    if "floor" in contacts:
        rows.append((0.0, 0.0, 1.0, prm[engine.P_FLOOR] + r, engine.KIND_FLOOR))
        kinds.append("floor")
    if "net" in contacts and net_mounted:
        rows.append((-1.0, 0.0, 0.0, -(prm[engine.P_NETX] - r), engine.KIND_NET))
        rows.append((1.0, 0.0, 0.0, prm[engine.P_NETX] + r, engine.KIND_NET))
        kinds += ["net", "net"]
    ev = np.empty((len(rows), engine.EV_COLS))
    for k, (nx, ny, nz, d, kind) in enumerate(rows):
        engine.set_event(ev, k, nx, ny, nz, d, 0.0, kind, engine.FLAG_TERMINAL)
    return ev, kinds


def sample_flight(
    state: np.ndarray,
    times: np.ndarray,
    config: PhysicsConfig | None = None,
    contacts: Collection[str] = ("table", "net"),
) -> SampledFlight:
    """One ball from ``state`` (9,: p_TB, v_TB, w_B in frame T) at t = 0, sampled at ``times``
    (s, non-decreasing, >= 0), flown by the compiled engine (RK4 steps of ``config.step``,
    contacts located inside the step, the impact law of ``config.bounce``).

    ``contacts``: any of ``CONTACT_KINDS`` ("table": the playing surface over the table's area;
    "net": both faces of the net, when ``config.table.net_mounted``; "floor"); an empty
    collection gives free flight. ``config.table.surface_z`` (m) places the playing surface off
    z_T = 0: the engine then runs in a frame shifted by it (the flight does not depend on
    height), the floor staying at ``floor_z`` in T. A ball that comes to rest on a surface stays
    there. Each contact ends an engine call and the next starts its own step grid from it.
    """
    config = config or PhysicsConfig()
    table = config.table
    contacts = tuple(contacts)
    unknown = sorted(set(contacts) - set(CONTACT_KINDS))
    if unknown:
        raise ValueError(f"unknown contacts {unknown}; choose from {CONTACT_KINDS}")
    if not np.isfinite(table.surface_z):
        raise ValueError(f"table.surface_z must be finite, got {table.surface_z!r}")
    times = np.asarray(times, dtype=float).reshape(-1)
    if not np.all(np.isfinite(times)) or np.any(times < 0.0) or np.any(np.diff(times) < 0.0):
        raise ValueError("times must be finite, >= 0 and non-decreasing (s)")
    dz = table.surface_z
    s = as_batch("ball state", state, 9, n=1)[0].copy()
    s[2] -= dz  # the engine's frame: the playing surface at z = 0
    if "table" in contacts:
        check_outside_table("ball position", s[None, :3], table, config.ball_radius)
    prm = replace(config, table=replace(table, surface_z=0.0, net_mounted=True)).param_vector()
    prm[engine.P_FLOOR] = table.floor_z - dz
    ev, kinds = _flight_events(prm, contacts, table.net_mounted)
    rk = np.zeros(engine.RACKET_COLS)
    rec = np.empty((ev.shape[0], 4))
    out = np.zeros(engine.OUT_COLS)
    states = np.empty((times.size, 9))
    c_t, c_p, c_kind = [], [], []
    t, rest_t = 0.0, float("nan")
    for i, t_sample in enumerate(times):
        for _ in range(engine.MAX_EVENTS + 1):
            if not (np.isnan(rest_t) and t < t_sample):
                break
            rec[:] = np.nan
            status = engine.fly(s, t_sample - t, config.step, prm, ev, rk, rec, out)
            if status == engine.STATUS_TIME:
                t = t_sample
                break
            hit = np.flatnonzero(~np.isnan(rec[:, 0]))  # the call ends at its first contact
            k = int(hit[0])
            c_t.append(t + rec[k, 0])
            c_p.append(rec[k, 1:4] + (0.0, 0.0, dz))
            c_kind.append(kinds[k])
            t += out[0]
            if status == engine.STATUS_REST:
                rest_t = t
        else:
            raise RuntimeError(
                f"sample_flight: more than {engine.MAX_EVENTS} contacts before t = {t_sample} s "
                "(a trapped ball)"
            )
        states[i] = s
        states[i, 2] += dz
    return SampledFlight(
        t=times,
        state=states,
        contact_t=np.array(c_t),
        contact_p=np.array(c_p).reshape(-1, 3),
        contact_kind=tuple(c_kind),
        rest_t=rest_t,
    )
