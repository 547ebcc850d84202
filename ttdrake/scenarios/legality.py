"""The legality filter every scenario applies: fly a launch to the hitting plane and keep it or not.

A ball is legal when, flown with the physics (drag, Magnus, the configured bounce model):

1. it bounces ``server_bounces`` times on the opponent's half before it crosses the net (1 for a
   serve, 0 for a rally stroke or a ball machine), without touching the net;
2. it then bounces exactly once on the robot's half (0 <= x_T <= net, |y_T| <= half width) and
   touches nothing else on its way to the hitting plane x_T = HIT_PLANE_X;
3. it arrives there moving towards the robot (v_x < 0) inside the hitting window: ball centre
   ``z_min <= z_T <= z_max`` and ``|y_T| <= y_max``.

The flight is split at the plane x_T = net - r - 1 mm (just past the net's robot-side face) so the
two halves' bounces are counted separately. A ball that bounces within those last 21 mm before
the net on the robot's side is counted on the opponent's side and rejected (a negligible bias).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.simulate import fly_to_plane
from ttdrake.physics.table import HIT_PLANE_X


@dataclass
class HitWindow:
    """Where a ball counts as hittable on the hitting plane (frame T, metres)."""

    z_min: float = 0.05  # m, lowest ball-centre height above the table surface
    z_max: float = 0.60  # m, highest ball-centre height above the table surface
    y_max: float = 0.60  # m, largest |y_T| of the ball centre
    plane_x: float = HIT_PLANE_X  # m, the hitting plane x_T

    def __post_init__(self) -> None:
        if not self.z_min < self.z_max:
            raise ValueError(f"HitWindow needs z_min < z_max, got {self.z_min}, {self.z_max}")
        if not self.y_max > 0.0:
            raise ValueError(f"HitWindow.y_max must be > 0, got {self.y_max}")

    def contains(self, hit_state: np.ndarray) -> np.ndarray:
        """True where the (N, 9) states lie inside the window and move towards the robot."""
        s = np.asarray(hit_state, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                np.isfinite(s).all(axis=1)
                & (s[:, 3] < 0.0)
                & (s[:, 2] >= self.z_min)
                & (s[:, 2] <= self.z_max)
                & (np.abs(s[:, 1]) <= self.y_max)
            )


@dataclass(frozen=True)
class HitArrival:
    """Launches flown to the hitting plane (arrays of length N)."""

    hit_state: np.ndarray  # (N, 9) p_TB, v_TB, w_B at the hitting plane (NaN where not arrived)
    hit_time: np.ndarray  # (N,) s from the launch (NaN where not arrived)
    legal: np.ndarray  # (N,) bool, passed every rule in the module docstring
    robot_bounce: np.ndarray  # (N, 3) the bounce on the robot's half (NaN where none)


def fly_to_hitting_plane(
    launch: np.ndarray,
    server_bounces: np.ndarray | int,
    config: PhysicsConfig,
    window: HitWindow,
) -> HitArrival:
    """Fly (N, 9) launch states (frame T, x_T beyond the net) to the hitting plane and judge them.

    ``server_bounces`` (scalar or (N,)) is how many bounces the ball must make on the opponent's
    half before the net: 1 for a serve, 0 otherwise.
    """
    launch = np.atleast_2d(np.asarray(launch, dtype=float))
    n = launch.shape[0]
    need = np.broadcast_to(np.asarray(server_bounces, dtype=np.int64), (n,))
    table = config.table
    if (launch[:, 0] <= table.net_x).any():
        raise ValueError("every launch must start beyond the net (x_T > net_x)")
    split_x = table.net_x - config.ball_radius - 1e-3
    first = fly_to_plane(launch, split_x, config)
    with np.errstate(invalid="ignore"):
        ok = first.arrived & ~first.touched_net & (first.table_bounces == need)
        served_on_opp = table.on_opponent_half(first.first_bounce[:, 0], first.first_bounce[:, 1])
    ok &= (need == 0) | served_on_opp
    ok &= first.state[:, 3] < 0.0
    hit_state = np.full((n, 9), np.nan)
    hit_time = np.full(n, np.nan)
    robot_bounce = np.full((n, 3), np.nan)
    idx = np.flatnonzero(ok)
    if idx.size:
        second = fly_to_plane(first.state[idx], window.plane_x, config)
        fb = second.first_bounce
        with np.errstate(invalid="ignore"):
            ok2 = (
                second.arrived
                & ~second.touched_net
                & (second.table_bounces == 1)
                & table.on_robot_half(fb[:, 0], fb[:, 1])
            )
        ok2 &= window.contains(second.state)
        ok[idx] = ok2
        good = idx[ok2]
        hit_state[good] = second.state[ok2]
        hit_time[good] = first.time[good] + second.time[ok2]
        robot_bounce[good] = fb[ok2]
    return HitArrival(hit_state=hit_state, hit_time=hit_time, legal=ok, robot_bounce=robot_bounce)
