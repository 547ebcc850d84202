"""APRG and PRG (Tebbe et al. 2021): one-step actor-critic on reward parameters.

- Critic Q(s, a) predicts the reward parameters (landing x, landing y, height h) of action a on
  hitting state s; the goal is not an input. Trained by supervised L2 on every stored
  (s, a, reward parameters), full batch while the buffer is small.
- Actor mu(s, g) maps the hitting state and the goal to an action; trained to maximise the
  paper's reward of the critic's prediction, R(Q(s, mu(s, g)), g), with the critic held fixed.
  Because the critic does not see the goal, the actor can be trained on any goal: it is trained
  on the stored states paired with their goals and, with ``goal_jitter``, on goals around them.
- APRG post-optimises each chosen action by gradient ascent on R(Q(s, a), g) w.r.t. a, starting
  from mu(s, g); PRG (post_opt_steps = 0) uses mu(s, g) as it is.
- Warm-up: the first ``warmup`` episodes use a pretested action plus Gaussian noise.

Units at the API: hitting states in frame T (m, m/s, rad/s), goals in m, actions physical
(alpha rad, beta rad, speed m/s). Inside, everything is scaled (``problem.scale_state``) and
actions normalised to [-1, 1]^3.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ttdrake.learning.buffer import ReplayBuffer
from ttdrake.learning.problem import (
    ACTION_HIGH,
    ACTION_LOW,
    GOAL_CENTRE,
    GOAL_SCALE,
    STATE_CENTRE,
    STATE_SCALE,
    action_to_normalised,
    action_to_physical,
    scale_goal,
    scale_state,
)
from ttdrake.learning.reward import HEIGHT_WEIGHT
from ttdrake.physics.table import BALL_RADIUS

# Scaling of the critic's targets: (landing x - 2.2) / 0.5, landing y / 0.5, h / 0.3.
PARAM_CENTRE = np.array([2.2, 0.0, 0.0])
PARAM_SCALE = np.array([0.5, 0.5, 0.3])
FILE_FORMAT = "ttdrake-aprg-1"


@dataclass(frozen=True)
class AprgConfig:
    """Hyperparameters. Defaults: hand-picked on the serve scenario; the Optuna-tuned values
    (benchmarks/tune.py) are loaded by the benchmarks from ttdrake.learning's tuned files."""

    hidden: int = 64  # units per hidden layer, critic and actor
    layers: int = 2  # hidden layers
    ensemble: int = 1  # critics averaged (1: the paper's single critic)
    # Also feed the critic a drag-free, elastic-racket estimate of the return (see
    # ``prior_features``): a model-driven variant, not the paper's. False: the paper's critic.
    critic_prior: bool = False
    critic_lr: float = 2e-3  # Adam learning rate of the critic
    actor_lr: float = 1e-3  # Adam learning rate of the actor
    weight_decay: float = 1e-5  # L2 on the critic's weights (AdamW)
    critic_steps: int = 100  # critic gradient steps per episode (the paper's S)
    actor_steps: int = 25  # actor gradient steps per episode
    batch_size: int = 256  # minibatch; the whole buffer while it is smaller
    warmup: int = 30  # episodes of random actions around the pretested action
    # Normalised pretested action: alpha 0, beta 24 deg, 1.25 m/s (near the serve's best fixed
    # action, ttdrake.scenarios.spread.find_fixed_action: beta 30 deg, 1.25 m/s).
    warmup_action: tuple[float, float, float] = (0.0, 0.8, 0.25)
    warmup_std: float = 0.3  # std of the warm-up noise (normalised units)
    explore_std: float = 0.0  # std of Gaussian noise on actions after the warm-up
    post_opt_steps: int = 30  # APRG post-optimisation steps; 0 gives PRG
    post_opt_lr: float = 0.05  # Adam step size of the post-optimisation (normalised units)
    # Trust region of the post-optimisation: each normalised action component stays within this
    # distance of the actor's mu(s, g), where the critic has seen data (2: the whole box, the
    # paper's unconstrained post-optimisation).
    post_opt_radius: float = 2.0
    goal_jitter: float = 0.1  # m, std of extra goals around the stored ones for the actor
    seed: int = 0  # seeds the networks' initialisation and every draw of the agent

    def __post_init__(self) -> None:
        ints = (
            "hidden",
            "layers",
            "ensemble",
            "critic_steps",
            "actor_steps",
            "batch_size",
            "warmup",
        )
        for name in ints:
            if int(getattr(self, name)) < (0 if name in ("warmup", "actor_steps") else 1):
                raise ValueError(f"AprgConfig.{name} must be positive, got {getattr(self, name)}")
        if self.post_opt_steps < 0:
            raise ValueError("AprgConfig.post_opt_steps must be >= 0")
        for name in ("critic_lr", "actor_lr", "post_opt_lr", "post_opt_radius"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AprgConfig.{name} must be > 0")
        if len(self.warmup_action) != 3 or not np.all(np.abs(self.warmup_action) <= 1.0):
            raise ValueError("AprgConfig.warmup_action must be 3 values in [-1, 1]")


def mlp(n_in: int, n_out: int, hidden: int, layers: int, out_act: nn.Module | None) -> nn.Module:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.SiLU()]
        width = hidden
    mods.append(nn.Linear(width, n_out))
    if out_act is not None:
        mods.append(out_act)
    return nn.Sequential(*mods)


N_PRIOR_FEATURES = 5
_GRAVITY = 9.81


def prior_features(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """A rough, differentiable model of the return, as extra critic inputs (N, 5).

    From the scaled hitting state and the normalised action: the racket normal n(alpha, beta),
    the paper's elastic racket bounce v' = v + 2 ((v_R - v) . n) n, and the drag-free ballistic
    landing point of v' from the hitting point. Drag, Magnus, spin and the real bounce laws are
    left for the network to learn as corrections. Returns v' / 5 m/s and (landing - (2.2, 0)) /
    0.5 m, clipped to a few units so that wild actions do not produce huge inputs.
    """
    centre = torch.as_tensor(STATE_CENTRE, dtype=s.dtype)
    scale = torch.as_tensor(STATE_SCALE, dtype=s.dtype)
    x = s * scale + centre
    p, v = x[..., 0:3], x[..., 3:6]
    lo = torch.as_tensor(ACTION_LOW, dtype=a.dtype)
    hi = torch.as_tensor(ACTION_HIGH, dtype=a.dtype)
    u = lo + 0.5 * (a + 1.0) * (hi - lo)
    alpha, beta, speed = u[..., 0], u[..., 1], u[..., 2]
    n = torch.stack(
        [torch.cos(beta) * torch.cos(alpha), torch.cos(beta) * torch.sin(alpha), torch.sin(beta)],
        -1,
    )
    v_r = torch.stack([speed, torch.zeros_like(speed), torch.zeros_like(speed)], -1)
    v_out = v + 2.0 * ((v_r - v) * n).sum(-1, keepdim=True) * n
    height = torch.clamp(p[..., 2] - BALL_RADIUS, min=0.0)
    vz = v_out[..., 2]
    t_land = (vz + torch.sqrt(vz**2 + 2.0 * _GRAVITY * height + 1e-6)) / _GRAVITY
    land = p[..., :2] + v_out[..., :2] * t_land.unsqueeze(-1)
    feats = torch.cat([v_out / 5.0, (land - torch.tensor([2.2, 0.0])) / 0.5], -1)
    return torch.clamp(feats, -5.0, 5.0)


class EnsembleMLP(nn.Module):
    """K independent MLPs evaluated together with batched matrix products; outputs their mean.

    ``members(x)`` gives every member's output (K, N, n_out); ``forward`` their mean (N, n_out).
    Each member starts from its own random weights; all are trained on the same batches, so the
    mean averages out their independent fitting errors.
    """

    def __init__(self, n_in: int, n_out: int, hidden: int, layers: int, k: int) -> None:
        super().__init__()
        sizes = [n_in] + [hidden] * layers + [n_out]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / np.sqrt(a)  # nn.Linear's default initialisation
            self.weights.append(nn.Parameter(torch.empty(k, a, b).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(k, 1, b).uniform_(-bound, bound)))

    def members(self, x: torch.Tensor) -> torch.Tensor:
        h = x.unsqueeze(0).expand(self.weights[0].shape[0], *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = nn.functional.silu(h)
        return h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.members(x).mean(0)


def predicted_reward(params_scaled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """R(Q, g) = -|g - g_a| - 0.07 h from scaled critic outputs; goal in metres."""
    centre = torch.as_tensor(PARAM_CENTRE, dtype=params_scaled.dtype)
    scale = torch.as_tensor(PARAM_SCALE, dtype=params_scaled.dtype)
    p = params_scaled * scale + centre
    dist = torch.sqrt(((goal - p[..., :2]) ** 2).sum(-1) + 1e-8)
    return -dist - HEIGHT_WEIGHT * p[..., 2]


class AprgAgent:
    """The agent the learning loop and the Drake AprgPolicy system call (see module docstring)."""

    def __init__(self, config: AprgConfig | None = None) -> None:
        self.config = config or AprgConfig()
        c = self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(c.seed)
            n_in = 12 + (N_PRIOR_FEATURES if c.critic_prior else 0)
            self.critic = EnsembleMLP(n_in, 3, c.hidden, c.layers, c.ensemble)
            self.actor = mlp(11, 3, c.hidden, c.layers, nn.Tanh())
        # foreach: one kernel per step for all parameters (the nets are tiny; overhead dominates).
        self.critic_opt = torch.optim.AdamW(
            self.critic.parameters(), lr=c.critic_lr, weight_decay=c.weight_decay, foreach=True
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        self.rng = np.random.default_rng(c.seed)
        self.buffer = ReplayBuffer()
        self.episodes_seen = 0
        self._goal_centre = torch.as_tensor(GOAL_CENTRE, dtype=torch.float32)
        self._goal_scale = torch.as_tensor(GOAL_SCALE, dtype=torch.float32)

    # ---- acting -------------------------------------------------------------------------------
    @property
    def warming_up(self) -> bool:
        return self.episodes_seen < self.config.warmup

    def act(
        self,
        hit_state: np.ndarray,
        goal: np.ndarray,
        explore: bool = True,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Physical action (alpha rad, beta rad, speed m/s) for one or N hitting states.

        During the warm-up (and with ``explore``) the action is drawn around the pretested one;
        afterwards it is mu(s, g), post-optimised for APRG, plus exploration noise if configured.
        Noise comes from ``rng`` when given (e.g. a Drake context's), else the agent's own.
        """
        s = np.atleast_2d(np.asarray(hit_state, dtype=float))
        g = np.atleast_2d(np.asarray(goal, dtype=float))
        if s.shape[1] != 9 or g.shape[1] != 2 or len(s) != len(g):
            raise ValueError(
                f"act needs hit states (N, 9) and goals (N, 2); got {s.shape}, {g.shape}"
            )
        if not (np.isfinite(s).all() and np.isfinite(g).all()):
            raise ValueError("act: hit state or goal has a non-finite entry (NaN or inf)")
        c = self.config
        rng = self.rng if rng is None else rng
        if explore and self.warming_up:
            a = np.asarray(c.warmup_action) + rng.normal(0.0, c.warmup_std, (len(s), 3))
        else:
            a = self.policy_action(s, g)
            if explore and c.explore_std > 0.0:
                a = a + rng.normal(0.0, c.explore_std, a.shape)
        phys = action_to_physical(np.clip(a, -1.0, 1.0))
        return phys[0] if np.ndim(hit_state) == 1 else phys

    def policy_action(self, hit_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Normalised greedy action: mu(s, g), post-optimised when post_opt_steps > 0."""
        s = torch.as_tensor(scale_state(hit_state), dtype=torch.float32)
        g_scaled = torch.as_tensor(scale_goal(goal), dtype=torch.float32)
        g = torch.as_tensor(goal, dtype=torch.float32)
        with torch.no_grad():
            a0 = self.actor(torch.cat([s, g_scaled], dim=-1))
        if self.config.post_opt_steps == 0:
            return a0.numpy().astype(float)
        return self.post_optimise(s, g, a0)

    def post_optimise(self, s: torch.Tensor, g: torch.Tensor, a0: torch.Tensor) -> np.ndarray:
        """Gradient ascent on R(Q(s, a), g) w.r.t. a from a0, each iterate projected onto the
        box [-1, 1]^3 and the trust region |a - a0| <= post_opt_radius; returns the best one."""
        r_max = self.config.post_opt_radius
        lo = torch.clamp(a0 - r_max, min=-1.0)
        hi = torch.clamp(a0 + r_max, max=1.0)
        a = a0.clone().requires_grad_(True)
        opt = torch.optim.Adam([a], lr=self.config.post_opt_lr)
        for p in self.critic.parameters():
            p.requires_grad_(False)
        try:
            best_a = a0.clone()
            with torch.no_grad():
                best_r = predicted_reward(self._q(s, a0), g)
            for _ in range(self.config.post_opt_steps):
                r = predicted_reward(self._q(s, a), g)
                with torch.no_grad():
                    better = r > best_r
                    best_r = torch.where(better, r, best_r)
                    best_a[better] = a[better]
                opt.zero_grad()
                (-r.sum()).backward()
                opt.step()
                with torch.no_grad():
                    a.copy_(torch.minimum(torch.maximum(a, lo), hi))
            with torch.no_grad():
                r = predicted_reward(self._q(s, a), g)
                better = r > best_r
                best_a[better] = a[better]
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        return best_a.numpy().astype(float)

    def _critic_input(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        if self.config.critic_prior:
            return torch.cat([s, a, prior_features(s, a)], -1)
        return torch.cat([s, a], -1)

    def _q(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """The critic's scaled reward parameters for scaled states and normalised actions."""
        return self.critic(self._critic_input(s, a))

    def predict(self, hit_state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The critic's reward parameters (landing x, y, h; metres) for physical actions."""
        s = torch.as_tensor(scale_state(np.atleast_2d(hit_state)), dtype=torch.float32)
        a = torch.as_tensor(action_to_normalised(np.atleast_2d(action)), dtype=torch.float32)
        with torch.no_grad():
            out = self._q(s, a).numpy()
        return out * PARAM_SCALE + PARAM_CENTRE

    # ---- learning -----------------------------------------------------------------------------
    def observe(
        self, hit_state: np.ndarray, goal: np.ndarray, action: np.ndarray, params: np.ndarray
    ) -> None:
        """Store one or N episodes: observed hitting state, goal, physical action executed (as
        commanded), reward parameters (landing x, landing y, h; metres)."""
        s = np.atleast_2d(hit_state)
        g = np.atleast_2d(goal)
        a = np.atleast_2d(action)
        p = np.atleast_2d(params)
        for name, arr in (("hit state", s), ("goal", g), ("action", a), ("reward params", p)):
            if not np.isfinite(arr).all():
                raise ValueError(f"observe: {name} has a non-finite entry (NaN or inf)")
        self.buffer.add(
            scale_state(s), g, action_to_normalised(a), (p - PARAM_CENTRE) / PARAM_SCALE
        )
        self.episodes_seen += len(s)

    def train(self) -> dict[str, float]:
        """S critic steps, then the actor's steps, on the buffer. Returns the last losses."""
        if len(self.buffer) == 0:
            return {"critic_loss": float("nan"), "actor_loss": float("nan")}
        c = self.config
        data = self.buffer.tensors()
        n = len(self.buffer)
        critic_loss = actor_loss = float("nan")
        for _ in range(c.critic_steps):
            idx = self._batch(n)
            x = self._critic_input(data["state"][idx], data["action"][idx])
            # Every member fits the targets on its own (the loss of the members, not the mean).
            loss = ((self.critic.members(x) - data["params"][idx]) ** 2).mean()
            self.critic_opt.zero_grad()
            loss.backward()
            self.critic_opt.step()
            critic_loss = float(loss.detach())
        for p in self.critic.parameters():
            p.requires_grad_(False)
        try:
            for _ in range(c.actor_steps):
                idx = self._batch(n)
                s = data["state"][idx]
                g = data["goal"][idx]
                if c.goal_jitter > 0.0:
                    noise = torch.as_tensor(
                        self.rng.normal(0.0, c.goal_jitter, (len(idx), 2)), dtype=torch.float32
                    )
                    g = torch.cat([g, g + noise])
                    s = torch.cat([s, s])
                g_in = (g - self._goal_centre) / self._goal_scale
                a = self.actor(torch.cat([s, g_in], -1))
                loss = -predicted_reward(self._q(s, a), g).mean()
                self.actor_opt.zero_grad()
                loss.backward()
                self.actor_opt.step()
                actor_loss = float(loss.detach())
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def _batch(self, n: int) -> np.ndarray:
        if n <= self.config.batch_size:
            return np.arange(n)
        return self.rng.choice(n, self.config.batch_size, replace=False)

    # ---- files --------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write weights, config, optimiser states and the buffer to one file (torch format)."""
        torch.save(
            {
                "format": FILE_FORMAT,
                "config": dataclasses.asdict(self.config),
                "critic": self.critic.state_dict(),
                "actor": self.actor.state_dict(),
                "critic_opt": self.critic_opt.state_dict(),
                "actor_opt": self.actor_opt.state_dict(),
                "buffer": self.buffer.state_dict(),
                "episodes_seen": self.episodes_seen,
                "rng": self.rng.bit_generator.state,
            },
            Path(path),
        )

    @classmethod
    def load(cls, path: str | Path) -> AprgAgent:
        """Read a file written by ``save``; raises ValueError for any other file."""
        try:
            blob = torch.load(Path(path), map_location="cpu", weights_only=False)
        except (OSError, RuntimeError, EOFError) as exc:
            raise ValueError(f"{path} is not a readable agent file: {exc}") from exc
        except Exception as exc:  # unpickling errors of any kind: not our file
            raise ValueError(f"{path} is not a ttdrake APRG agent file: {exc}") from exc
        if not isinstance(blob, dict) or blob.get("format") != FILE_FORMAT:
            raise ValueError(f"{path} is not a ttdrake APRG agent file ({FILE_FORMAT})")
        cfg = blob["config"]
        cfg["warmup_action"] = tuple(cfg["warmup_action"])
        agent = cls(AprgConfig(**cfg))
        agent.critic.load_state_dict(blob["critic"])
        agent.actor.load_state_dict(blob["actor"])
        agent.critic_opt.load_state_dict(blob["critic_opt"])
        agent.actor_opt.load_state_dict(blob["actor_opt"])
        agent.buffer.load_state_dict(blob["buffer"])
        agent.episodes_seen = int(blob["episodes_seen"])
        agent.rng.bit_generator.state = blob["rng"]
        return agent

    def load_weights_from(self, other: AprgAgent) -> None:
        """Copy another agent's network weights (the policy system's between-stroke swap)."""
        self.critic.load_state_dict(other.critic.state_dict())
        self.actor.load_state_dict(other.actor.state_dict())
