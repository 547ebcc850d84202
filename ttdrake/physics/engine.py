"""Compiled flight engine: RK4 steps with contact events located inside the step.

Every ball integrates on a fixed grid of steps of length ``h``. After each step the signed
distance of the ball to every active event plane is checked; a sign change is located by
regula falsi (Illinois) on the RK4 map itself, phi(tau) = g(RK4(y, tau)), so the contact point is
a zero of the same integrator to 1e-13 m, not the nearest step boundary. At the contact the
velocity and spin are reset by the impact law of ``bounce.py``; the step then finishes its
remainder, so the grid (and the result) does not depend on where contacts fall.

Event planes are rows of ``EV_COLS`` floats: the plane's unit normal n (pointing to the side the
ball starts on), its offset d, its normal speed nv, the event kind and its flags, with the signed
distance g(p, t) = n . p - d - nv t (t from the start of the call). A crossing is g going from
>= -EPS_G to < 0.

Kinds (and what their condition and response are):
- TABLE: the playing surface z = r; counts only above the table's area; table bounce.
- FLOOR: z = floor + r; table bounce law with the table's coefficients.
- NET: a face of the net at x = x_net -+ r; counts where |y| <= the net's half length and the
  centre is lower than net top + r (the cord clips balls up to one radius above it); net bounce.
- RACKET: the blade's plane moving at v_R; counts inside the blade ellipse; racket bounce. With
  the TERMINAL flag, a crossing outside the blade ends the call as a miss.
- MARK: a plane with no physics; with TERMINAL it ends the call, else its first crossing is only
  recorded.

The flight ODE (``_accel``), its RK4 step (``rk4``) and the impact law (``impact_law``) here are
the library's only copy of the ball physics: ``flight.py`` and ``bounce.py`` are the numpy-array
API over them (the row kernels ``accel_rows``, ``rk4_rows``, ``impact_rows``); the tests keep an
independent numpy oracle (tests/physics/reference_physics.py).

Units SI, frame T throughout.

Every compiled function that calls ``fly`` lives in this file: numba's cache is invalidated per
source file, so a caller cached in another module would keep running an old ``fly``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# ---- parameter vector layout ------------------------------------------------------------------
P_KD, P_KM, P_G, P_R = 0, 1, 2, 3
P_TL, P_TW, P_NETX, P_NETH, P_NETY, P_FLOOR = 4, 5, 6, 7, 8, 9
P_ET, P_MUT, P_ER, P_MUR, P_EN, P_MUN = 10, 11, 12, 13, 14, 15
P_BA, P_BB, P_K, P_VREST = 16, 17, 18, 19
N_PARAMS = 20

# ---- event rows -------------------------------------------------------------------------------
EV_NX, EV_NY, EV_NZ, EV_D, EV_NV, EV_KIND, EV_FLAGS = 0, 1, 2, 3, 4, 5, 6
EV_COLS = 7
KIND_TABLE, KIND_FLOOR, KIND_NET, KIND_RACKET, KIND_MARK = 0, 1, 2, 3, 4
FLAG_TERMINAL = 1

# Racket row: p_R at t = 0 (3), v_R (3), blade axes y_R (3) and z_R (3).
RACKET_COLS = 12

# ---- return status ----------------------------------------------------------------------------
STATUS_TIME = -1  # reached t_end
STATUS_MISS = -2  # crossed a terminal racket plane outside the blade
STATUS_REST = -3  # came to rest on a surface (normal speed after a bounce below v_rest)
STATUS_MAX_EVENTS = -4  # more contacts than MAX_EVENTS in one call (a trapped ball)

EPS_G = 1e-9  # m, a plane counts as crossed from g >= -EPS_G (contact exactly at the start)
LOCATE_TOL = 1e-13  # m, |g| at the located contact
MAX_EVENTS = 64  # contacts in one call before giving up
OUT_COLS = 5  # fly()'s out: t_final, grid steps, highest z, contacts, table contacts


@njit(cache=True, inline="always")
def _accel(vx, vy, vz, wx, wy, wz, kd, km, g):
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    ax = -kd * speed * vx + km * (wy * vz - wz * vy)
    ay = -kd * speed * vy + km * (wz * vx - wx * vz)
    az = -kd * speed * vz + km * (wx * vy - wy * vx) - g
    return ax, ay, az


@njit(cache=True)
def rk4(px, py, pz, vx, vy, vz, wx, wy, wz, h, kd, km, g):
    """One RK4 step of the flight ODE; returns the new (px, py, pz, vx, vy, vz)."""
    a1x, a1y, a1z = _accel(vx, vy, vz, wx, wy, wz, kd, km, g)
    hh = 0.5 * h
    v2x, v2y, v2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
    a2x, a2y, a2z = _accel(v2x, v2y, v2z, wx, wy, wz, kd, km, g)
    v3x, v3y, v3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
    a3x, a3y, a3z = _accel(v3x, v3y, v3z, wx, wy, wz, kd, km, g)
    v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
    a4x, a4y, a4z = _accel(v4x, v4y, v4z, wx, wy, wz, kd, km, g)
    h6 = h / 6.0
    return (
        px + h6 * (vx + 2.0 * v2x + 2.0 * v3x + v4x),
        py + h6 * (vy + 2.0 * v2y + 2.0 * v3y + v4y),
        pz + h6 * (vz + 2.0 * v2z + 2.0 * v3z + v4z),
        vx + h6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
        vy + h6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
        vz + h6 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
    )


@njit(cache=True)
def impact_law(vx, vy, vz, wx, wy, wz, nx, ny, nz, vsx, vsy, vsz, e, mu, k, r):
    """The impact law of bounce.py on floats: velocity v and spin w of the ball meeting a surface
    of normal n moving at vs; returns (v', w') as 6 floats. The library's one copy: ``impact``
    here, ``bounce.impact`` / ``bounce.table_bounce`` (through ``impact_rows``) and the
    estimators' table bounce (``estimation.flight_kernels.table_bounce``) call it."""
    ux, uy, uz = vx - vsx, vy - vsy, vz - vsz
    un = ux * nx + uy * ny + uz * nz
    utx, uty, utz = ux - un * nx, uy - un * ny, uz - un * nz
    # slip of the contact point: u_t - r (w x n)
    sx = utx - r * (wy * nz - wz * ny)
    sy = uty - r * (wz * nx - wx * nz)
    sz = utz - r * (wx * ny - wy * nx)
    s = math.sqrt(sx * sx + sy * sy + sz * sz)
    c_roll = k / (1.0 + k)
    p_max = mu * (1.0 + e) * abs(un)
    if c_roll * s > p_max:
        f = -p_max / s
    else:
        f = -c_roll
    ptx, pty, ptz = f * sx, f * sy, f * sz
    kr = k * r
    return (
        vsx + utx + ptx - e * un * nx,
        vsy + uty + pty - e * un * ny,
        vsz + utz + ptz - e * un * nz,
        wx - (ny * ptz - nz * pty) / kr,
        wy - (nz * ptx - nx * ptz) / kr,
        wz - (nx * pty - ny * ptx) / kr,
    )


@njit(cache=True)
def impact(v, w, n, vs, e, mu, k, r):
    """The impact law of bounce.py on 3-vectors; writes the new velocity and spin into v and w."""
    q = impact_law(
        v[0], v[1], v[2], w[0], w[1], w[2], n[0], n[1], n[2], vs[0], vs[1], vs[2], e, mu, k, r
    )
    v[0], v[1], v[2] = q[0], q[1], q[2]
    w[0], w[1], w[2] = q[3], q[4], q[5]


# ---- row kernels: the numpy API of flight.py and bounce.py ----------------------------------
# Arrays (n, 3) float64, C-contiguous; one row per ball. They call the scalar functions above, so
# the library has one copy of the flight ODE, RK4 and the impact law.


def as_rows(*arrays):
    """Broadcast (..., 3) arrays together; returns (the broadcast shape, a list of C-contiguous
    (n, 3) float64 copies) for the row kernels. Reshape their results back to that shape."""
    full = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in arrays))
    shape = full[0].shape
    if shape[-1:] != (3,):
        raise ValueError(f"expected arrays of shape (..., 3), got the broadcast shape {shape}")
    return shape, [np.ascontiguousarray(a.reshape(-1, 3)) for a in full]


@njit(cache=True)
def accel_rows(V, W, kd, km, g, out):
    """Flight acceleration (m/s^2) of each row's velocity V[i] and spin W[i] into out[i]."""
    for i in range(V.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _accel(
            V[i, 0], V[i, 1], V[i, 2], W[i, 0], W[i, 1], W[i, 2], kd, km, g
        )


@njit(cache=True)
def rk4_rows(P, V, W, h, kd, km, g, P_out, V_out):
    """One ``rk4`` step of length h (s) per row; the new state into P_out, V_out."""
    for i in range(P.shape[0]):
        q = rk4(
            P[i, 0], P[i, 1], P[i, 2], V[i, 0], V[i, 1], V[i, 2],
            W[i, 0], W[i, 1], W[i, 2], h, kd, km, g,
        )  # fmt: skip
        P_out[i, 0], P_out[i, 1], P_out[i, 2] = q[0], q[1], q[2]
        V_out[i, 0], V_out[i, 1], V_out[i, 2] = q[3], q[4], q[5]


@njit(cache=True)
def impact_rows(V, W, N, VS, e, mu, k, r, V_out, W_out):
    """``impact_law`` per row (surface normal N[i], surface velocity VS[i]) into V_out, W_out."""
    for i in range(V.shape[0]):
        q = impact_law(
            V[i, 0], V[i, 1], V[i, 2], W[i, 0], W[i, 1], W[i, 2],
            N[i, 0], N[i, 1], N[i, 2], VS[i, 0], VS[i, 1], VS[i, 2], e, mu, k, r,
        )  # fmt: skip
        V_out[i, 0], V_out[i, 1], V_out[i, 2] = q[0], q[1], q[2]
        W_out[i, 0], W_out[i, 1], W_out[i, 2] = q[3], q[4], q[5]


@njit(cache=True, inline="always")
def _gval(ev, k, px, py, pz, t):
    return (
        ev[k, EV_NX] * px + ev[k, EV_NY] * py + ev[k, EV_NZ] * pz - ev[k, EV_D] - ev[k, EV_NV] * t
    )


@njit(cache=True)
def locate_crossing(
    px, py, pz, vx, vy, vz, wx, wy, wz, hs, kd, km, g, nx, ny, nz, d, nv, t, g0, g1
):  # fmt: skip
    """Where inside a step of length hs from time t the ball crosses the plane
    n . p = d + nv t, given the signed distances g0 at the step's start and g1 < 0 at its end:
    Illinois regula falsi on phi(tau) = g(RK4(y, tau), t + tau), to |g| < LOCATE_TOL. Returns
    (tau, the RK4 state (p, v) at tau). The one contact locator: ``fly`` and the estimators'
    table contact (``estimation.flight_kernels.step_with_bounce``) call it."""
    a, fa, b, fb = 0.0, g0, hs, g1
    side = 0
    c = 0.0
    st = (px, py, pz, vx, vy, vz)
    for _ in range(60):
        den = fb - fa
        # Equal end values (a start within EPS_G below the plane after a slow bounce): fall
        # back to bisection rather than divide by zero.
        c = (a * fb - b * fa) / den if den != 0.0 else 0.5 * (a + b)
        c = min(max(c, 0.0), hs)  # a start below the plane gives a bracket at 0
        st = rk4(px, py, pz, vx, vy, vz, wx, wy, wz, c, kd, km, g)
        fc = nx * st[0] + ny * st[1] + nz * st[2] - d - nv * (t + c)
        if abs(fc) < LOCATE_TOL or b - a < 1e-15:
            break
        if fc > 0.0:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = c, fc
            if side == -1:
                fa *= 0.5
            side = -1
    return c, st


@njit(cache=True)
def _condition(kind, px, py, pz, t, prm, rk):
    """Whether a located crossing is a contact (see the module docstring)."""
    if kind == KIND_TABLE:
        return px >= 0.0 and px <= prm[P_TL] and abs(py) <= 0.5 * prm[P_TW]
    if kind == KIND_NET:
        return abs(py) <= prm[P_NETY] and pz < prm[P_NETH] + prm[P_R] and pz > -prm[P_R]
    if kind == KIND_RACKET:
        qx = px - (rk[0] + rk[3] * t)
        qy = py - (rk[1] + rk[4] * t)
        qz = pz - (rk[2] + rk[5] * t)
        cy = (qx * rk[6] + qy * rk[7] + qz * rk[8]) / prm[P_BA]
        cz = (qx * rk[9] + qy * rk[10] + qz * rk[11]) / prm[P_BB]
        return cy * cy + cz * cz <= 1.0
    return True


@njit(cache=True)
def fly(s, t_end, h, prm, ev, rk, rec, out):
    """Integrate one ball from t = 0 to t_end with the events ``ev``.

    s: state (9,) = p, v, w, updated in place. rec: (K, 4) first crossing of each event that
    counted (t, x, y, z), left untouched for events that did not occur. out: (OUT_COLS,) gets
    (t_final, grid steps taken, highest z reached, contacts, table contacts). Returns a status:
    >= 0 the index of the terminal event that ended the call, or one of the STATUS_* codes.
    """
    kd, km, g = prm[P_KD], prm[P_KM], prm[P_G]
    r = prm[P_R]
    px, py, pz, vx, vy, vz = s[0], s[1], s[2], s[3], s[4], s[5]
    w = s[6:9].copy()
    vel = np.empty(3)
    nrm = np.empty(3)
    vsurf = np.zeros(3)
    n_ev = ev.shape[0]
    t = 0.0
    steps = 0
    contacts = 0
    table_contacts = 0
    zmax = pz
    status = STATUS_TIME
    done = False
    while t < t_end and not done:
        t_target = min(t + h, t_end)
        steps += 1
        sub = 0
        while True:
            sub += 1
            if sub > MAX_EVENTS:
                status = STATUS_MAX_EVENTS
                done = True
                break
            hs = t_target - t
            qx, qy, qz, ux, uy, uz = rk4(px, py, pz, vx, vy, vz, w[0], w[1], w[2], hs, kd, km, g)
            best = -1
            best_tau = hs + 1.0
            best_state = (qx, qy, qz, ux, uy, uz)
            for k in range(n_ev):
                if int(ev[k, EV_KIND]) == KIND_MARK and not np.isnan(rec[k, 0]):
                    continue  # a recording plane counts once
                g0 = _gval(ev, k, px, py, pz, t)
                g1 = _gval(ev, k, qx, qy, qz, t_target)
                if not (g0 >= -EPS_G and g1 < 0.0):
                    continue
                c, st = locate_crossing(
                    px, py, pz, vx, vy, vz, w[0], w[1], w[2], hs, kd, km, g,
                    ev[k, EV_NX], ev[k, EV_NY], ev[k, EV_NZ], ev[k, EV_D], ev[k, EV_NV], t,
                    g0, g1,
                )  # fmt: skip
                if c >= best_tau:
                    continue
                kind = int(ev[k, EV_KIND])
                terminal = (int(ev[k, EV_FLAGS]) & FLAG_TERMINAL) != 0
                ok = _condition(kind, st[0], st[1], st[2], t + c, prm, rk)
                if ok or (kind == KIND_RACKET and terminal):
                    best, best_tau, best_state = k, c, st
            if best < 0:
                px, py, pz, vx, vy, vz = qx, qy, qz, ux, uy, uz
                t = t_target
                break
            # Move to the contact and act on it.
            px, py, pz, vx, vy, vz = best_state
            t = t + best_tau
            kind = int(ev[best, EV_KIND])
            terminal = (int(ev[best, EV_FLAGS]) & FLAG_TERMINAL) != 0
            if np.isnan(rec[best, 0]):
                rec[best, 0], rec[best, 1], rec[best, 2], rec[best, 3] = t, px, py, pz
            if kind == KIND_RACKET and terminal:
                if not _condition(kind, px, py, pz, t, prm, rk):
                    status = STATUS_MISS
                    done = True
                    break
            if kind != KIND_MARK:
                vel[0], vel[1], vel[2] = vx, vy, vz
                nrm[0], nrm[1], nrm[2] = ev[best, EV_NX], ev[best, EV_NY], ev[best, EV_NZ]
                vsurf[0] = vsurf[1] = vsurf[2] = 0.0
                if kind == KIND_TABLE or kind == KIND_FLOOR:
                    e, mu = prm[P_ET], prm[P_MUT]
                elif kind == KIND_NET:
                    e, mu = prm[P_EN], prm[P_MUN]
                else:
                    e, mu = prm[P_ER], prm[P_MUR]
                    vsurf[0], vsurf[1], vsurf[2] = rk[3], rk[4], rk[5]
                impact(vel, w, nrm, vsurf, e, mu, prm[P_K], r)
                vx, vy, vz = vel[0], vel[1], vel[2]
                contacts += 1
                if kind == KIND_TABLE:
                    table_contacts += 1
                if kind == KIND_TABLE or kind == KIND_FLOOR:
                    if vz < prm[P_VREST]:
                        vx = vy = vz = 0.0
                        status = STATUS_REST
                        done = True
                        break
                if contacts >= MAX_EVENTS:
                    status = STATUS_MAX_EVENTS
                    done = True
                    break
            if terminal:
                status = best
                done = True
                break
            if t >= t_target:
                break
        if pz > zmax:
            zmax = pz
    s[0], s[1], s[2], s[3], s[4], s[5] = px, py, pz, vx, vy, vz
    s[6], s[7], s[8] = w[0], w[1], w[2]
    out[0], out[1], out[2], out[3], out[4] = t, steps, zmax, contacts, table_contacts
    return status


@njit(cache=True)
def set_event(ev, k, nx, ny, nz, d, nv, kind, flags):
    ev[k, EV_NX], ev[k, EV_NY], ev[k, EV_NZ] = nx, ny, nz
    ev[k, EV_D], ev[k, EV_NV] = d, nv
    ev[k, EV_KIND], ev[k, EV_FLAGS] = kind, flags


@njit(cache=True)
def scene_events(prm, with_racket, n_r, rk):
    """Events of a free ball in the scene: table, floor, both net faces and optionally a racket."""
    r = prm[P_R]
    ev = np.empty((5 if with_racket else 4, EV_COLS))
    set_event(ev, 0, 0.0, 0.0, 1.0, r, 0.0, KIND_TABLE, 0)
    set_event(ev, 1, 0.0, 0.0, 1.0, prm[P_FLOOR] + r, 0.0, KIND_FLOOR, 0)
    set_event(ev, 2, -1.0, 0.0, 0.0, -(prm[P_NETX] - r), 0.0, KIND_NET, 0)
    set_event(ev, 3, 1.0, 0.0, 0.0, prm[P_NETX] + r, 0.0, KIND_NET, 0)
    if with_racket:
        d = n_r[0] * rk[0] + n_r[1] * rk[1] + n_r[2] * rk[2] + r
        nv = n_r[0] * rk[3] + n_r[1] * rk[4] + n_r[2] * rk[5]
        set_event(ev, 4, n_r[0], n_r[1], n_r[2], d, nv, KIND_RACKET, 0)
    return ev


# ---- stroke outcome ---------------------------------------------------------------------------
# Columns of the stroke kernel's output row.
SO_HIT, SO_CT, SO_CX, SO_CY, SO_CZ = 0, 1, 2, 3, 4
SO_END, SO_LX, SO_LY, SO_LT, SO_H, SO_ZMAX, SO_STEPS = 5, 6, 7, 8, 9, 10, 11
SO_COLS = 12
END_LANDED, END_NET, END_NEVER = 0, 1, 2


@njit(cache=True)
def stroke_one(ball, rk, n_r, x_goal, prm, h, t_contact_max, t_flight_max, row):
    """Fly one ball onto the racket and its return to the first crossing of z = r.

    ball: (9,) state at t = 0 in frame T. rk: racket row (p_R at t = 0, v_R, y_R, z_R).
    n_r: the face normal x_R. Writes a row of SO_COLS floats.
    """
    r = prm[P_R]
    s = ball.copy()
    out = np.zeros(OUT_COLS)
    # Phase 1: to the racket plane.
    ev1 = np.empty((1, EV_COLS))
    d = n_r[0] * rk[0] + n_r[1] * rk[1] + n_r[2] * rk[2] + r
    nv = n_r[0] * rk[3] + n_r[1] * rk[4] + n_r[2] * rk[5]
    set_event(ev1, 0, n_r[0], n_r[1], n_r[2], d, nv, KIND_RACKET, FLAG_TERMINAL)
    rec1 = np.full((1, 4), np.nan)
    st1 = fly(s, t_contact_max, h, prm, ev1, rk, rec1, out)
    steps = out[1]
    hit = st1 == 0
    row[SO_HIT] = 1.0 if hit else 0.0
    row[SO_CT], row[SO_CX], row[SO_CY], row[SO_CZ] = rec1[0, 0], rec1[0, 1], rec1[0, 2], rec1[0, 3]
    # Phase 2: the returned (or missed) ball to the table-surface plane.
    return_flight(s, hit, rec1[0, 1], x_goal, -np.inf, prm, h, t_flight_max, row)
    row[SO_STEPS] += steps


@njit(cache=True)
def return_flight(s, hit, x_contact, x_goal, z_max_before, prm, h, t_flight_max, row):
    """The second phase of ``stroke_one``: fly a returned (``hit``) or missed ball from state
    ``s`` (modified in place) to the first crossing of z = r and fill the row's SO_END, SO_LX,
    SO_LY, SO_LT (from the start of this phase), SO_H, SO_ZMAX and SO_STEPS (this phase's steps).
    ``x_contact`` is the ball centre's x at the racket contact (for h); unused for a miss.
    ``z_max_before``: the highest centre height since the contact, for a flight that starts
    after it (-inf when ``s`` is the state at the contact)."""
    r = prm[P_R]
    out = np.zeros(OUT_COLS)
    rk = np.zeros(RACKET_COLS)
    if hit:
        x_mid = 0.5 * (x_contact + x_goal)
        ev2 = np.empty((3, EV_COLS))
        set_event(ev2, 0, 0.0, 0.0, 1.0, r, 0.0, KIND_MARK, FLAG_TERMINAL)
        set_event(ev2, 1, -1.0, 0.0, 0.0, -(prm[P_NETX] - r), 0.0, KIND_NET, FLAG_TERMINAL)
        set_event(ev2, 2, -1.0, 0.0, 0.0, -x_mid, 0.0, KIND_MARK, 0)
    else:
        ev2 = np.empty((1, EV_COLS))
        set_event(ev2, 0, 0.0, 0.0, 1.0, r, 0.0, KIND_MARK, FLAG_TERMINAL)
    rec2 = np.full((ev2.shape[0], 4), np.nan)
    st2 = fly(s, t_flight_max, h, prm, ev2, rk, rec2, out)
    row[SO_STEPS] = out[1]
    row[SO_ZMAX] = max(out[2], z_max_before)
    if st2 == 0:
        row[SO_END] = END_LANDED
        row[SO_LX], row[SO_LY], row[SO_LT] = rec2[0, 1], rec2[0, 2], rec2[0, 0]
    elif st2 == 1:
        row[SO_END] = END_NET
        # The ball drops at the net: its landing point is taken where it met the net.
        row[SO_LX], row[SO_LY], row[SO_LT] = prm[P_NETX], rec2[1, 2], rec2[1, 0]
    else:
        row[SO_END] = END_NEVER
        row[SO_LX] = row[SO_LY] = row[SO_LT] = np.nan
    if hit and not np.isnan(rec2[2, 0]):
        row[SO_H] = rec2[2, 3]
    else:
        row[SO_H] = row[SO_ZMAX]


@njit(cache=True, parallel=True)
def stroke_batch(balls, rks, n_rs, x_goals, prm, h, t_contact_max, t_flight_max, rows):
    for i in prange(balls.shape[0]):
        stroke_one(
            balls[i], rks[i], n_rs[i], x_goals[i], prm, h, t_contact_max, t_flight_max, rows[i]
        )


@njit(cache=True, parallel=True)
def scene_batch(states, t_end, h, prm, ev, statuses, outs):
    """Fly N free balls (no racket) with the scene's events for t_end; states updated in place."""
    rk = np.zeros(RACKET_COLS)
    for i in prange(states.shape[0]):
        rec = np.full((ev.shape[0], 4), np.nan)
        statuses[i] = fly(states[i], t_end, h, prm, ev, rk, rec, outs[i])


@njit(cache=True)
def scene_serial(states, t_end, h, prm, ev, statuses, outs):
    """``scene_batch`` in the calling thread: for a few balls, where waking the thread pool
    for every short period costs more than the flight itself."""
    rk = np.zeros(RACKET_COLS)
    for i in range(states.shape[0]):
        rec = np.full((ev.shape[0], 4), np.nan)
        statuses[i] = fly(states[i], t_end, h, prm, ev, rk, rec, outs[i])


@njit(cache=True, parallel=True)
def plane_batch(states, t_max, h, prm, ev, rec_all, outs, statuses):
    """Fly N balls with the events ``ev`` (per-ball records rec_all (N, K, 4)) for t_max."""
    rk = np.zeros(RACKET_COLS)
    for i in prange(states.shape[0]):
        statuses[i] = fly(states[i], t_max, h, prm, ev, rk, rec_all[i], outs[i])
