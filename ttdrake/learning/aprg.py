"""APRG and PRG (Tebbe et al. 2021): one-step actor-critic on reward parameters.

- Critic Q(s, a) predicts the reward parameters (landing x, landing y, height h) of action a on
  hitting state s; the goal is not an input. Trained by supervised L2 on every stored
  (s, a, reward parameters), full batch while the buffer is small.
- Actor mu(s, g) maps the hitting state and the goal to an action; trained to maximise the
  paper's reward of the critic's prediction, R(Q(s, mu(s, g)), g), with the critic held fixed.
  Because the critic does not see the goal, the actor can be trained on any goal: it is trained
  on the stored states paired with their goals and, with ``goal_jitter``, on goals around them.
- APRG post-optimises each chosen action by gradient ascent on R(Q(s, a), g) w.r.t. a, starting
  from mu(s, g); PRG (post_opt_steps = 0) uses mu(s, g) as it is. We also start it from the
  ``post_opt_starts`` stored actions the critic rates best for this (s, g) and keep the best
  end point: an ascent from a saturated mu(s, g) alone can climb into a false optimum of the
  critic and stay (the learning issue's lock-up; ``ttdrake.learning.recovery`` tells it).
- Warm-up: the first ``warmup`` episodes use a pretested action plus Gaussian noise.
- Critics: the paper's network on (s, a); with ``critic_prior`` it also gets drag-free
  model features (``critic_terms``); with ``critic_model`` it is the library's stroke physics
  with fitted constants plus the network as a residual (``model_prior``; not the paper's).
- Recovery (``ttdrake.learning.recovery``): while fewer than half of the last 10 balls return,
  the agent explores around its returned actions, and it redraws its actor when that begins.

Determinism (``ttdrake.learning.determinism``): each episode's draws (warm-up and exploration
noise, minibatches, goal jitter) come from generators seeded by (seed, episode, stream), the
episode being the number stored (``episodes_seen``); the networks start from
``torch.manual_seed(seed)``; the torch arithmetic runs on one thread whatever the process's
``torch.set_num_threads``. ``state_dict`` holds every number the next step depends on, so an
agent restored from it continues bit for bit.

Units at the API: hitting states in frame T (m, m/s, rad/s), goals in m, actions physical
(alpha rad, beta rad, speed m/s). Inside, everything is scaled (``problem.scale_state``) and
actions normalised to [-1, 1]^3.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ttdrake.learning.buffer import ReplayBuffer
from ttdrake.learning.critic_terms import (  # noqa: F401 (re-exported)
    N_PRIOR_FEATURES,
    PARAM_CENTRE,
    PARAM_SCALE,
    PriorTerms,
    predicted_cost,
    predicted_reward,
    prior_features,
    prior_features_from,
    prior_state_terms,
)
from ttdrake.learning.determinism import EpisodeGenerators, one_torch_thread
from ttdrake.learning.model_prior import ModelPrior, PriorFunction
from ttdrake.learning.networks import EnsembleMLP, Layers, mlp  # noqa: F401 (re-exported)
from ttdrake.learning.problem import (
    GOAL_CENTRE,
    GOAL_SCALE,
    STATE_CENTRE,
    STATE_SCALE,
    action_to_normalised,
    action_to_physical,
    scale_goal,
    scale_state,
)
from ttdrake.learning.recovery import (
    collapse_began,
    collapsed,
    explore_around_returned,
    reinitialise,
    returned_from_params,
)
from ttdrake.learning.run_log import write_atomic

FILE_FORMAT = "ttdrake-aprg-1"
# The agent's random streams within an episode: acting (warm-up and exploration noise) and
# training (minibatches, goal jitter), each seeded by (seed, episode, stream).
POST_OPT_POOL = 512  # stored actions (the latest) the post-optimisation's extra starts come from
ACT_STREAM = 0
TRAIN_STREAM = 1


@dataclass
class AprgConfig:
    """Hyperparameters. Defaults: hand-picked on the serve scenario; the Optuna-tuned values
    (benchmarks/tune.py) are loaded by the benchmarks from ttdrake.learning's tuned files.
    A plain dataclass, so that scenarios load it (``learning.agent``)."""

    hidden: int = 64  # units per hidden layer, critic and actor
    layers: int = 2  # hidden layers
    ensemble: int = 1  # critics averaged (1: the paper's single critic)
    # Also feed the critic a drag-free, elastic-racket estimate of the return (see
    # ``prior_features``): a model-driven variant, not the paper's. False: the paper's critic.
    critic_prior: bool = False
    # The full-model prior (``ttdrake.learning.model_prior``): the critic is the library's stroke
    # physics with this nominal bounce model ("paper" or "realistic") plus a learned residual;
    # "" (off): the critic is the network alone.
    critic_model: str = ""
    # Refit the model's uncertain constants (racket contact, mount, observation offset) to the
    # stored returns every this many balls (0: never, the nominal values throughout).
    model_fit_every: int = 5
    critic_lr: float = 2e-3  # Adam learning rate of the critic
    actor_lr: float = 1e-3  # Adam learning rate of the actor
    weight_decay: float = 1e-5  # L2 on the critic's weights (AdamW)
    critic_steps: int = 100  # critic gradient steps per episode (the paper's S)
    actor_steps: int = 25  # actor gradient steps per episode
    batch_size: int = 256  # minibatch; the whole buffer while it is smaller
    warmup: int = 30  # episodes of random actions around the pretested action
    # Normalised pretested action: alpha 0, beta 24 deg, 1.25 m/s (near the serve's best fixed
    # action, ttdrake.scenarios.spread.find_fixed_action: beta 30 deg, 1.25 m/s).
    warmup_action: list[float] = field(default_factory=lambda: [0.0, 0.8, 0.25])
    warmup_std: float = 0.3  # std of the warm-up noise (normalised units)
    explore_std: float = 0.0  # std of Gaussian noise on actions after the warm-up
    post_opt_steps: int = 30  # APRG post-optimisation steps; 0 gives PRG
    post_opt_lr: float = 0.05  # Adam step size of the post-optimisation (normalised units)
    # Trust region of the post-optimisation: each normalised action component stays within this
    # distance of the actor's mu(s, g), where the critic has seen data (2: the whole box, the
    # paper's unconstrained post-optimisation).
    post_opt_radius: float = 2.0
    # Extra starts of the post-optimisation: the stored actions with the best predicted reward
    # for this (s, g), among the last POST_OPT_POOL stored (0: from mu(s, g) only, the paper's).
    post_opt_starts: int = 3
    # Recovery (ttdrake.learning.recovery): while the agent's own collapse signal is up (fewer
    # than half of the last 10 balls returned after the warm-up), an exploring act() explores
    # around the stored action that returned and that the critic rates best, with this std
    # (normalised units), instead of trusting the actor and the post-optimisation.
    recover: bool = True
    recovery_std: float = 0.1
    goal_jitter: float = 0.1  # m, std of extra goals around the stored ones for the actor
    seed: int = 0  # seeds the networks' initialisation and every draw of the agent

    def __post_init__(self) -> None:
        self.warmup_action = [float(a) for a in self.warmup_action]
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
        if self.post_opt_steps < 0 or self.post_opt_starts < 0 or not self.recovery_std >= 0.0:
            raise ValueError(
                "AprgConfig.post_opt_steps, post_opt_starts and recovery_std must be >= 0"
            )
        for name in ("critic_lr", "actor_lr", "post_opt_lr", "post_opt_radius"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"AprgConfig.{name} must be > 0")
        if len(self.warmup_action) != 3 or not np.all(np.abs(self.warmup_action) <= 1.0):
            raise ValueError("AprgConfig.warmup_action must be 3 values in [-1, 1]")
        if self.critic_model not in ("", "paper", "realistic"):
            raise ValueError(
                f"AprgConfig.critic_model must be '', 'paper' or 'realistic', got "
                f"{self.critic_model!r}"
            )
        if int(self.model_fit_every) < 0:
            raise ValueError("AprgConfig.model_fit_every must be >= 0")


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
        self.model = ModelPrior(c.critic_model) if c.critic_model else None
        if self.model is not None:  # the residual starts at zero: Q = M from the first ball
            with torch.no_grad():
                self.critic.weights[-1].zero_()
                self.critic.biases[-1].zero_()
        # foreach: one kernel per step for all parameters (the nets are tiny; overhead dominates).
        self.critic_opt = torch.optim.AdamW(
            self.critic.parameters(), lr=c.critic_lr, weight_decay=c.weight_decay, foreach=True
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        self.buffer = ReplayBuffer()
        self.episodes_seen = 0
        self.actor_redrawn_at = -1  # episodes_seen when the recovery last redrew the actor
        self._rngs = EpisodeGenerators(c.seed)
        self._goal_centre = torch.as_tensor(GOAL_CENTRE, dtype=torch.float32)
        self._goal_scale = torch.as_tensor(GOAL_SCALE, dtype=torch.float32)

    # ---- acting -------------------------------------------------------------------------------
    @property
    def warming_up(self) -> bool:
        return self.episodes_seen < self.config.warmup

    def rng(self, stream: int) -> np.random.Generator:
        """The generator of ``stream`` (ACT_STREAM, TRAIN_STREAM) for the current episode, seeded
        by (seed, episodes_seen, stream) when the episode starts and continued by later calls
        within it."""
        return self._rngs.get(self.episodes_seen, stream)

    @one_torch_thread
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
        Noise comes from ``rng`` when given (e.g. a Drake context's), else the agent's own
        generator of this episode (``rng(ACT_STREAM)``).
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
        rng = self.rng(ACT_STREAM) if rng is None else rng
        if explore and self.warming_up:
            a = np.asarray(c.warmup_action) + rng.normal(0.0, c.warmup_std, (len(s), 3))
        elif explore and c.recover and self.recovering:
            a = explore_around_returned(self, s, g, rng)
        else:
            a = self.policy_action(s, g)
            if explore and c.explore_std > 0.0:
                a = a + rng.normal(0.0, c.explore_std, a.shape)
        phys = action_to_physical(np.clip(a, -1.0, 1.0))
        return phys[0] if np.ndim(hit_state) == 1 else phys

    @property
    def recovering(self) -> bool:
        """Whether the agent's own collapse signal is up: ``recovery.collapsed`` on the stored
        balls, each returned where its stored landing point is on the opponent's half."""
        return collapsed(self.stored_returned(), self.config.warmup)

    def stored_returned(self, last: int | None = None) -> np.ndarray:
        """Whether each of the last stored balls (all: None) was returned, read from its stored
        landing point (``recovery.returned_from_params``)."""
        n = len(self.buffer) if last is None else last
        return returned_from_params(self.buffer.latest("params", n) * PARAM_SCALE + PARAM_CENTRE)

    @one_torch_thread
    def policy_action(self, hit_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Normalised greedy action: mu(s, g), post-optimised when post_opt_steps > 0."""
        x = torch.as_tensor(
            np.concatenate([scale_state(hit_state), scale_goal(goal)], axis=-1),
            dtype=torch.float32,
        )  # the actor's input (scaled state, scaled goal), one conversion
        with torch.no_grad():
            a0 = self.actor(x)
        if self.config.post_opt_steps == 0:
            return a0.numpy().astype(float)
        g = torch.as_tensor(goal, dtype=torch.float32)
        k = min(self.config.post_opt_starts, len(self.buffer))
        if k == 0:
            return self.post_optimise(x[..., :9], g, a0)
        # Every state's ascent from mu(s, g) and from its k best-rated stored actions, batched.
        s, g, a0 = x[..., :9].reshape(-1, 9), g.reshape(-1, 2), a0.reshape(-1, 3)
        n, pool = len(s), self.buffer.tensors()["action"][-POST_OPT_POOL:]
        rated = self.rate_actions(s, g, pool)
        best = pool[torch.topk(rated, k, dim=1, largest=False).indices]  # (n, k, 3)
        starts = torch.cat([a0.unsqueeze(1), best], 1).reshape(-1, 3)
        s, g = s.repeat_interleave(k + 1, 0), g.repeat_interleave(k + 1, 0)
        ends = torch.as_tensor(self.post_optimise(s, g, starts), dtype=torch.float32)
        with torch.no_grad():
            cost = predicted_cost(self._q(s, ends, g), g).reshape(n, k + 1)
        chosen = ends.reshape(n, k + 1, 3)[torch.arange(n), torch.argmin(cost, 1)]
        return chosen.reshape(np.shape(hit_state)[:-1] + (3,)).numpy().astype(float)

    def post_optimise(self, s: torch.Tensor, g: torch.Tensor, a0: torch.Tensor) -> np.ndarray:
        """Gradient ascent on R(Q(s, a), g) w.r.t. a from a0, each iterate projected onto the
        box [-1, 1]^3 and the trust region |a - a0| <= post_opt_radius; returns the best one.

        The ascent is torch.optim.Adam's (default betas and eps, bias-corrected), written out on
        the (N, 3) tensor: at this size the optimiser object, backward() and toggling the critic's
        requires_grad cost more than the arithmetic. The critic runs on its ``detached`` weights
        and the state-only part of its input is computed once. The same numbers, step by step, as
        Adam with (-R).sum().backward() on the critic's ``forward``.
        """
        c = self.config
        a0 = a0.detach()
        layers = self.critic.detached()
        terms = prior_state_terms(s) if c.critic_prior else None

        base = self._model_base(s, g)

        def cost(a: torch.Tensor) -> torch.Tensor:  # -R(Q(s, a), g), (N,)
            if terms is None:
                x = torch.cat([s, a], -1)
            else:
                x = torch.cat([s, a, prior_features_from(terms, a)], -1)
            q = self.critic(x, layers)
            return predicted_cost(q if base is None else q + base(a), g)

        lo = torch.clamp(a0 - c.post_opt_radius, min=-1.0)
        hi = torch.clamp(a0 + c.post_opt_radius, max=1.0)
        beta1, beta2, eps = 0.9, 0.999, 1e-8  # torch.optim.Adam's defaults
        with torch.no_grad():
            best = cost(a0)
        best_a = a0
        a = a0.clone()
        m = torch.zeros_like(a)  # Adam's first and second moments
        v = torch.zeros_like(a)
        d_loss = torch.ones_like(best)  # d(sum cost) / d cost
        with torch.enable_grad():
            for k in range(1, c.post_opt_steps + 1):
                leaf = a.detach().requires_grad_(True)
                cost_k = cost(leaf)
                (grad,) = torch.autograd.grad(cost_k, leaf, d_loss)
                cost_k = cost_k.detach()
                better = cost_k < best
                best = torch.where(better, cost_k, best)
                best_a = torch.where(better.unsqueeze(-1), a, best_a)
                m.lerp_(grad, 1 - beta1)
                v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                denom = (v.sqrt() / (1 - beta2**k) ** 0.5).add_(eps)
                a.addcdiv_(m, denom, value=-c.post_opt_lr / (1 - beta1**k))
                a.clamp_(lo, hi)
        with torch.no_grad():
            better = cost(a) < best
        return torch.where(better.unsqueeze(-1), a, best_a).numpy().astype(float)

    def rate_actions(self, s: torch.Tensor, g: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The critic's cost -R of each of M actions (M, 3) for each of N scaled states and
        goals: (N, M)."""
        n, m = len(s), len(actions)
        g = g.repeat_interleave(m, 0)
        with torch.no_grad():
            q = self._q(s.repeat_interleave(m, 0), actions.repeat(n, 1), g)
            return predicted_cost(q, g).reshape(n, m)

    def _critic_input(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        if self.config.critic_prior:
            return torch.cat([s, a, prior_features(s, a)], -1)
        return torch.cat([s, a], -1)

    def _q(self, s: torch.Tensor, a: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """The critic's scaled reward parameters for scaled states and normalised actions; with
        the full-model prior, for goals g (m; None: the goal centre, for h)."""
        q = self.critic(self._critic_input(s, a))
        base = self._model_base(s, g)
        return q if base is None else q + base(a)

    def _model_base(self, s: torch.Tensor, g: torch.Tensor | None):
        """M(s, .) as a function of the normalised action (``model_prior.PriorFunction``) for
        scaled states s and goals g (None: the goal centre), or None without the model."""
        if self.model is None:
            return None
        state = s.detach().double().numpy() * STATE_SCALE + STATE_CENTRE
        goal_x = np.full(len(state), GOAL_CENTRE[0]) if g is None else g[:, 0].double().numpy()
        return lambda a: PriorFunction.apply(a, state, goal_x, self.model)

    @one_torch_thread
    def predict(
        self, hit_state: np.ndarray, action: np.ndarray, goal: np.ndarray | None = None
    ) -> np.ndarray:
        """The critic's reward parameters (landing x, y, h; metres) for physical actions; the
        full-model prior's h is for ``goal`` (m; None: the goal centre)."""
        s = torch.as_tensor(scale_state(np.atleast_2d(hit_state)), dtype=torch.float32)
        a = torch.as_tensor(action_to_normalised(np.atleast_2d(action)), dtype=torch.float32)
        g = None if goal is None else torch.as_tensor(np.atleast_2d(goal), dtype=torch.float64)
        with torch.no_grad():
            out = self._q(s, a, g).numpy()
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

    @one_torch_thread
    def train(self) -> dict[str, float]:
        """S critic steps, then the actor's steps, on the buffer. Returns the last losses."""
        if len(self.buffer) == 0:
            return {"critic_loss": float("nan"), "actor_loss": float("nan")}
        c = self.config
        data = self.buffer.tensors()
        n = len(self.buffer)
        critic_loss = actor_loss = float("nan")
        began = c.recover and collapse_began(self.stored_returned(), c.warmup)
        if began and self.actor_redrawn_at != self.episodes_seen:  # once (recovery's docstring)
            self.actor_redrawn_at = self.episodes_seen
            reinitialise(self.actor, int(self.rng(TRAIN_STREAM).integers(2**31)))
            self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        targets = data["params"]
        if self.model is not None:  # the network learns the residual of the model
            targets = targets - self._fit_model(data)
        for _ in range(c.critic_steps):
            idx = self._batch(n)
            x = self._critic_input(data["state"][idx], data["action"][idx])
            # Every member fits the targets on its own (the loss of the members, not the mean).
            loss = ((self.critic.members(x) - targets[idx]) ** 2).mean()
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
                        self.rng(TRAIN_STREAM).normal(0.0, c.goal_jitter, (len(idx), 2)),
                        dtype=torch.float32,
                    )
                    g = torch.cat([g, g + noise])
                    s = torch.cat([s, s])
                g_in = (g - self._goal_centre) / self._goal_scale
                a = self.actor(torch.cat([s, g_in], -1))
                loss = -predicted_reward(self._q(s, a, g), g).mean()
                self.actor_opt.zero_grad()
                loss.backward()
                self.actor_opt.step()
                actor_loss = float(loss.detach())
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def _fit_model(self, data: dict[str, torch.Tensor]) -> torch.Tensor:
        """Refit the model's constants to the last POST_OPT_POOL stored balls when due (every
        ``model_fit_every`` balls), then M of every stored (s, a, goal), scaled (N, 3)."""
        state = data["state"].double().numpy() * STATE_SCALE + STATE_CENTRE
        action = data["action"].double().numpy()
        goal_x = data["goal"][:, 0].double().numpy()
        every = self.config.model_fit_every
        if every and self.episodes_seen % every == 0:
            recent = slice(-POST_OPT_POOL, None)
            params = data["params"][recent].double().numpy() * PARAM_SCALE + PARAM_CENTRE
            self.model.fit(
                state[recent], action_to_physical(action[recent]), goal_x[recent], params
            )
        base, _ = self.model.scaled(state, action, goal_x, jacobian=False)
        return torch.as_tensor(base, dtype=data["params"].dtype)

    def _batch(self, n: int) -> np.ndarray:
        if n <= self.config.batch_size:
            return np.arange(n)
        return self.rng(TRAIN_STREAM).choice(n, self.config.batch_size, replace=False)

    # ---- files --------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything the agent's next step depends on: config, weights, optimiser states,
        buffer, episodes seen and the generators' states (``load_state_dict`` restores it).
        A snapshot: a copy, so that training on afterwards (this agent's or an agent restored
        from it: torch's optimisers adopt the moment tensors they load) leaves it unchanged."""
        return copy.deepcopy(
            {
                "format": FILE_FORMAT,
                "config": dataclasses.asdict(self.config),
                "critic": self.critic.state_dict(),
                "actor": self.actor.state_dict(),
                "critic_opt": self.critic_opt.state_dict(),
                "actor_opt": self.actor_opt.state_dict(),
                "buffer": self.buffer.state_dict(),
                "episodes_seen": self.episodes_seen,
                "actor_redrawn_at": self.actor_redrawn_at,
                "rngs": self._rngs.state_dict(),
                "model_theta": None if self.model is None else self.model.theta.tolist(),
            }
        )

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict`` of an agent with this agent's config (ValueError otherwise):
        the agent then continues bit for bit as the one it came from. ``state`` is copied:
        training this agent leaves it unchanged."""
        state = copy.deepcopy(state)
        if state.get("format") != FILE_FORMAT:
            raise ValueError(f"not a ttdrake APRG agent state ({FILE_FORMAT})")
        if AprgConfig(**state["config"]) != self.config:
            raise ValueError(
                f"agent state of another config: {state['config']} (this agent: "
                f"{dataclasses.asdict(self.config)})"
            )
        self.critic.load_state_dict(state["critic"])
        self.actor.load_state_dict(state["actor"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.buffer.load_state_dict(state["buffer"])
        self.episodes_seen = int(state["episodes_seen"])
        self.actor_redrawn_at = int(state.get("actor_redrawn_at", -1))
        if self.model is not None and state.get("model_theta") is not None:
            self.model.theta = np.asarray(state["model_theta"], dtype=float)
        # Files from before per-episode generators hold no "rngs": fresh ones for this episode.
        fresh = {"seed": self.config.seed, "episode": self.episodes_seen, "streams": {}}
        self._rngs.load_state_dict(state.get("rngs", fresh))

    @classmethod
    def from_state_dict(cls, state: dict) -> AprgAgent:
        """A new agent from a ``state_dict`` (its config included)."""
        if not isinstance(state, dict) or state.get("format") != FILE_FORMAT:
            raise ValueError(f"not a ttdrake APRG agent state ({FILE_FORMAT})")
        agent = cls(AprgConfig(**state["config"]))
        agent.load_state_dict(state)
        return agent

    def save(self, path: str | Path) -> None:
        """Write ``state_dict`` (weights, config, optimiser states, buffer, generators) to one
        file (torch format), atomically (``run_log.write_atomic``): a kill leaves the old file
        or the new one."""
        write_atomic(path, lambda handle: torch.save(self.state_dict(), handle))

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
        return cls.from_state_dict(blob)

    def load_weights_from(self, other: AprgAgent) -> None:
        """Copy another agent's network weights (the policy system's between-stroke swap)."""
        self.critic.load_state_dict(other.critic.state_dict())
        self.actor.load_state_dict(other.actor.state_dict())
