"""Recorded rallies: incoming balls drawn from real ball states measured just after real hits.

Data: ``rallies.json`` from google-deepmind/competitive_robot_table_tennis (D'Ambrosio et al.,
"Achieving Human Level Competitive Robot Table Tennis", 2024; CC-BY-4.0): 13,088 ball states
(position m, velocity m/s, spin rad/s) in the data frame G just after a hit. They are not copied
into the project; the path is configuration (``RecordedConfig.path``), by default
``$TTDRAKE_DATA_DIR/gdm/rallies.json`` when the variable is set, else
``<repo>/../shared/data/gdm/rallies.json``.

Pipeline, done once when the scenario is built:

1. G -> T with ``ttdrake.physics.table`` (``position_G_to_T``, ``vector_G_to_T``).
2. Keep the balls struck on the opponent's side and travelling towards the robot: x_T > net,
   v_x < 0, and clear of the table top (centre above z_T = r where it is over the table).
3. Fly each with the scenario's physics through the legality filter (``legality``): a rally
   ball (no bounce before the net, then exactly one on the robot's half) or, where
   ``allow_serves``, a serve (one bounce on the server's half first); arriving inside the hit
   window. These legal hitting states form the pool.

``sample`` draws uniformly from the pool with replacement (the pool holds thousands of balls).
The real speeds and spins are kept; only the physics between the record and the hitting plane
is simulated. Goal: [2.4, 0] (*choose*; the paper's rally scenarios use it). ``launch`` is NaN
(the recorded ball is not a launch this project drew); the recorded state, in frame T, is kept
per pool entry in ``RecordedRallies.pool_record`` and returned as ``start``, from which a
closed-loop simulation flies the ball to its hitting state.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ttdrake.physics.config import PhysicsConfig
from ttdrake.physics.table import position_G_to_T, vector_G_to_T
from ttdrake.scenarios.base import IncomingBalls, OneGoal
from ttdrake.scenarios.launch import check_point
from ttdrake.scenarios.legality import HitWindow, fly_to_hitting_plane

DATA_ENV = "TTDRAKE_DATA_DIR"  # directory holding gdm/rallies.json
_REPO_ROOT = Path(__file__).resolve().parents[2]
_FIELDS = ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z", "w_vel_x", "w_vel_y", "w_vel_z")


def default_rallies_path() -> Path:
    """``$TTDRAKE_DATA_DIR/gdm/rallies.json``, else ``<repo>/../shared/data/gdm/rallies.json``."""
    env = os.environ.get(DATA_ENV)
    base = Path(env) if env else _REPO_ROOT.parent / "shared" / "data"
    return base / "gdm" / "rallies.json"


def load_rallies_G(path: Path | str) -> np.ndarray:
    """The recorded ball states (N, 9) in frame G: p (m), v (m/s), w (rad/s)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"recorded rallies not found at {path}. Set RecordedConfig.path (in a scenario file "
            "world.balls.recorded.path, or make_scenario('recorded_rallies', path=...)) or the "
            f"environment variable {DATA_ENV} to the directory that holds gdm/rallies.json "
            "(e.g. the project's ../shared/data)."
        )
    with path.open() as f:
        records = json.load(f)
    try:
        return np.array([[float(r[k]) for k in _FIELDS] for r in records], dtype=float)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: every record needs the fields {_FIELDS}") from exc


def records_to_T(states_G: np.ndarray) -> np.ndarray:
    """Ball states (N, 9) from frame G to frame T (positions with the offset, vectors rotated)."""
    s = np.asarray(states_G, dtype=float)
    return np.concatenate(
        [position_G_to_T(s[:, :3]), vector_G_to_T(s[:, 3:6]), vector_G_to_T(s[:, 6:9])], axis=1
    )


@dataclass
class RecordedConfig(OneGoal):
    """Incoming balls from recorded rallies (the world's physics is not part of it)."""

    path: str | None = None  # rallies.json; None: default_rallies_path()
    allow_serves: bool = True  # also keep recorded serves (one bounce on the server's half)
    goal: list[float] = field(default_factory=lambda: [2.4, 0.0])  # m, landing point (x_T, y_T)
    window: HitWindow = field(default_factory=HitWindow)  # hittable region on the hitting plane

    def __post_init__(self) -> None:
        self.goal = check_point("RecordedConfig.goal", self.goal, 2)


class RecordedRallies:
    """Incoming balls sampled from the legal part of the recorded rallies (see module)."""

    def __init__(
        self,
        config: RecordedConfig | None = None,
        name: str = "recorded_rallies",
        physics: PhysicsConfig | None = None,
    ) -> None:
        self.config = config or RecordedConfig()
        self.name = name
        self.physics = physics if physics is not None else PhysicsConfig()
        self.window = self.config.window
        path = Path(self.config.path) if self.config.path else default_rallies_path()
        records_T = records_to_T(load_rallies_G(path))
        self.n_records = records_T.shape[0]
        table = self.physics.table
        r = self.physics.ball_radius
        with np.errstate(invalid="ignore"):
            towards = (
                np.isfinite(records_T).all(axis=1)
                & (records_T[:, 0] > table.net_x)
                & (records_T[:, 3] < 0.0)
                & ((records_T[:, 2] > r) | (records_T[:, 0] > table.length + r))
            )
        candidates = records_T[towards]
        self.n_towards = candidates.shape[0]
        legal = np.zeros(candidates.shape[0], dtype=bool)
        hit_state = np.full((candidates.shape[0], 9), np.nan)
        hit_time = np.full(candidates.shape[0], np.nan)
        for bounces in (0, 1) if self.config.allow_serves else (0,):
            todo = np.flatnonzero(~legal)
            arrival = fly_to_hitting_plane(candidates[todo], bounces, self.physics, self.window)
            ok = todo[arrival.legal]
            legal[ok] = True
            hit_state[ok] = arrival.hit_state[arrival.legal]
            hit_time[ok] = arrival.hit_time[arrival.legal]
        if not legal.any():
            raise ValueError(f"no recorded ball in {path} is legal with this physics and window")
        self.pool_hit_state = hit_state[legal]  # (M, 9) legal hitting states, frame T
        self.pool_hit_time = hit_time[legal]  # (M,) s from the record to the hitting plane
        self.pool_record = candidates[legal]  # (M, 9) the recorded states, frame T

    @property
    def pool_size(self) -> int:
        return int(self.pool_hit_state.shape[0])

    def sample(self, rng: np.random.Generator, n: int, start_index: int = 0) -> IncomingBalls:
        """``n`` balls drawn uniformly with replacement from the pool (no episode dependence)."""
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        idx = rng.integers(0, self.pool_size, n)
        return IncomingBalls(
            hit_state=self.pool_hit_state[idx].copy(),
            hit_time=self.pool_hit_time[idx].copy(),
            goal=self.config.goal_at(np.arange(start_index, start_index + n)),
            launch=np.full((n, 9), np.nan),
            start=self.pool_record[idx].copy(),
        )
