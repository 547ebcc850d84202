"""``ttdrake demo``: one simulated stroke, from a serve to the returned ball's landing.

A serve leaves the opponent's end, bounces on the robot's half and reaches the hitting plane;
the racket meets it there with a fixed action; the returned ball flies to its landing. Printed
for both bounce models, in the paper's units (mm, degrees) at this edge.
"""

from __future__ import annotations

import argparse

import numpy as np

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.simulate import fly_to_plane
from ttdrake.physics.stroke import stroke_outcome_from_action
from ttdrake.physics.table import HIT_PLANE_X


def reward_mm(landing_xy: np.ndarray, goal_xy: np.ndarray, height: float) -> float:
    """The paper's reward -|g_d - g_a| - 0.07 h with lengths in mm."""
    return float(-1000.0 * np.linalg.norm(goal_xy - landing_xy) - 0.07 * 1000.0 * height)


def run(args: argparse.Namespace) -> int:
    goal = np.array(args.goal, dtype=float)
    # A serve from behind the opponent's end line towards the robot (frame T, SI units).
    serve = np.array([2.9, 0.15, 0.25, -5.0, -0.2, -0.5, 0.0, 0.0, 0.0])
    action = np.array([np.deg2rad(args.alpha), np.deg2rad(args.beta), args.speed])
    for name in ("paper", "realistic"):
        config = PhysicsConfig.named(name)
        arrival = fly_to_plane(serve, HIT_PLANE_X, config)
        if not arrival.arrived[0]:
            print(f"[{name}] the serve did not reach the hitting plane")
            continue
        hit_state = arrival.state[0]
        out = stroke_outcome_from_action(hit_state, action, goal[0], config)
        p, v, w = hit_state[:3], hit_state[3:6], hit_state[6:9]
        print(f"[{name} bounces]")
        print(
            f"  serve bounced {arrival.table_bounces[0]}x, first at "
            f"({1000 * arrival.first_bounce[0, 0]:.0f}, {1000 * arrival.first_bounce[0, 1]:.0f}) mm"
        )
        print(
            f"  hitting state after {arrival.time[0]:.3f} s: p = {np.round(1000 * p)} mm, "
            f"v = {np.round(v, 2)} m/s, w = {np.round(w, 1)} rad/s"
        )
        print(
            f"  action: alpha {args.alpha:.1f} deg, beta {args.beta:.1f} deg, "
            f"speed {args.speed:.2f} m/s"
        )
        if not out.hit[0]:
            print("  the blade missed the ball")
            continue
        lx, ly = out.landing_point[0]
        flag = next(
            label
            for label, on in (
                ("landed on the opponent's half", out.landed_opponent[0]),
                ("landed on the robot's own half", out.landed_own[0]),
                ("hit the net", out.net[0]),
                ("landed out", out.landed_out[0]),
                ("never landed", out.never[0]),
            )
            if on
        )
        print(f"  outcome: {flag}")
        if not out.never[0]:
            err = 1000.0 * np.linalg.norm(goal - out.landing_point[0])
            print(
                f"  landing point ({1000 * lx:.0f}, {1000 * ly:.0f}) mm, goal "
                f"({1000 * goal[0]:.0f}, {1000 * goal[1]:.0f}) mm, error {err:.0f} mm"
            )
            print(
                f"  height halfway h = {1000 * out.height[0]:.0f} mm, reward "
                f"{reward_mm(out.landing_point[0], goal, out.height[0]):.1f}"
            )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="simulate one stroke and print its outcome")
    p.add_argument("--alpha", type=float, default=0.0, help="racket yaw, deg [-20, 20]")
    p.add_argument("--beta", type=float, default=12.0, help="racket pitch, deg [-30, 30]")
    p.add_argument("--speed", type=float, default=1.2, help="racket speed along x, m/s [0, 2]")
    p.add_argument("--goal", type=float, nargs=2, default=(2.0, 0.0), help="goal x y, m (frame T)")
    p.set_defaults(func=run)
