import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from ttdrake.learning.aprg import AprgAgent, AprgConfig
from ttdrake.systems.aprg_policy import AprgPolicy

HIT = np.array([-0.2, 0.05, 0.25, -4.0, 0.2, 0.6, 0.0, 20.0, 0.0])


class SteppedPrediction(LeafSystem):
    """A hit prediction that refines at t = 0.05 s and again at t = 0.10 s."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("hit_prediction", 18, self._calc)

    @staticmethod
    def vector(t):
        v = np.zeros(18)
        v[0], v[1] = 1.0, 0.3
        v[2:11] = HIT
        if t >= 0.05:
            v[3] += 0.02  # the refined prediction moves the hit point 2 cm along y
        if t >= 0.10:
            v[3] += 0.02
        return v

    def _calc(self, context, out: BasicVector):
        out.SetFromVector(self.vector(context.get_time()))


def trained_agent(seed):
    agent = AprgAgent(AprgConfig(seed=seed, critic_steps=5, actor_steps=5, warmup=0))
    rng = np.random.default_rng(seed)
    s = np.tile(HIT, (20, 1)) + rng.normal(0, 0.01, (20, 9))
    a = np.tile([0.0, 0.4, 1.2], (20, 1)) + rng.normal(0, 0.05, (20, 3))
    p = np.column_stack([2.0 + a[:, 2] - 1.2, a[:, 0], 0.2 + 0 * a[:, 0]])
    agent.observe(s, np.tile([2.0, 0.0], (20, 1)), a, p)
    agent.train()
    return agent


def policy_on_stepped_prediction(agent):
    """(simulator, policy, its context): the policy on ``SteppedPrediction`` and the goal
    (2, 0) m."""
    builder = DiagramBuilder()
    pred = builder.AddSystem(SteppedPrediction())
    goal = builder.AddSystem(ConstantVectorSource(np.array([2.0, 0.0])))
    policy = builder.AddSystem(AprgPolicy(agent, period=0.01))
    builder.Connect(pred.get_output_port(), policy.GetInputPort("hit_prediction"))
    builder.Connect(goal.get_output_port(), policy.GetInputPort("goal"))
    sim = Simulator(builder.Build())
    return sim, policy, policy.GetMyContextFromRoot(sim.get_context())


def test_policy_runs_once_per_new_prediction_and_swaps_weights():
    agent = trained_agent(0)
    sim, policy, ctx = policy_on_stepped_prediction(agent)
    stroke0 = policy.GetOutputPort("stroke").Eval(ctx)
    assert np.isnan(stroke0[9])  # no stroke before the first update
    sim.AdvanceTo(0.04)
    assert policy.evaluations(ctx) == 1  # four ticks, one prediction
    stroke = policy.GetOutputPort("stroke").Eval(ctx)
    expected = agent.act(HIT, np.array([2.0, 0.0]), explore=False)
    np.testing.assert_allclose(stroke[6:9], expected, atol=1e-6)
    np.testing.assert_allclose(stroke[:6], HIT[:6])
    assert stroke[9] == 0.3
    sim.AdvanceTo(0.08)
    assert policy.evaluations(ctx) == 2  # the refined prediction ran the agent once more
    # New weights between strokes: the next prediction uses them, the current stroke stays.
    other = trained_agent(1)
    policy.set_agent(ctx, other)
    goal_xy = np.array([2.0, 0.0])
    s2 = HIT.copy()
    s2[1] += 0.02
    np.testing.assert_allclose(
        policy.GetOutputPort("action").Eval(ctx), agent.act(s2, goal_xy, explore=False), atol=1e-6
    )
    sim.AdvanceTo(0.12)
    assert policy.evaluations(ctx) == 3
    s3 = s2.copy()
    s3[1] += 0.02
    after = policy.GetOutputPort("action").Eval(ctx)
    np.testing.assert_allclose(after, other.act(s3, goal_xy, explore=False), atol=1e-6)
    assert not np.allclose(after, agent.act(s3, goal_xy, explore=False), atol=1e-4)


def test_a_later_decision_moves_the_action_in_force_by_at_most_the_limit():
    """The ball's later decisions change its action by at most ``max_action_change``: the arm
    is on its way to the first stroke's configuration. Without the limit the refined states'
    actions differ by more (a different goal here forces it)."""
    from ttdrake.systems.aprg_policy import DecisionRule

    class MovingGoal(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("goal", 2, self._calc)

        def _calc(self, context, out):
            out.SetFromVector([2.0, 0.0] if context.get_time() < 0.05 else [2.6, 0.5])

    limit = (0.01, 0.01, 0.05)
    actions = {}
    for name, rule in (
        ("free", DecisionRule()),
        ("limited", DecisionRule(max_action_change=limit)),
    ):
        builder = DiagramBuilder()
        pred = builder.AddSystem(SteppedPrediction())
        goal = builder.AddSystem(MovingGoal())
        policy = builder.AddSystem(AprgPolicy(trained_agent(0), period=0.01, rule=rule))
        builder.Connect(pred.get_output_port(), policy.GetInputPort("hit_prediction"))
        builder.Connect(goal.get_output_port(), policy.GetInputPort("goal"))
        sim = Simulator(builder.Build())
        ctx = policy.GetMyContextFromRoot(sim.get_context())
        sim.AdvanceTo(0.12)
        actions[name] = np.array([d.action for d in policy.decisions(ctx)])
    free, limited = actions["free"], actions["limited"]
    assert len(free) == len(limited) == 3
    np.testing.assert_allclose(limited[0], free[0])  # the first decision is the agent's own
    assert np.any(np.abs(free[1:] - free[0]) > np.array(limit))  # the agent would move further
    for k in (1, 2):
        assert np.all(np.abs(limited[k] - limited[k - 1]) <= np.array(limit) + 1e-12)


def test_the_policy_runs_an_agent_on_the_full_model_prior():
    """An agent whose critic is the library's stroke physics (no ball seen yet) in the Drake
    policy system: its action is the agent's, and it returns the ball (the model's own world)."""
    from ttdrake.learning.problem import action_to_normalised
    from ttdrake.physics.config import PhysicsConfig
    from ttdrake.physics.stroke import stroke_outcome_from_action

    agent = AprgAgent(AprgConfig(critic_model="paper", warmup=0, post_opt_radius=2.0, seed=2))
    sim, policy, ctx = policy_on_stepped_prediction(agent)
    sim.AdvanceTo(0.02)
    action = policy.GetOutputPort("action").Eval(ctx)
    np.testing.assert_allclose(action, agent.act(HIT, np.array([2.0, 0.0]), explore=False))
    assert np.all(np.abs(action_to_normalised(action)) <= 1.0)
    out = stroke_outcome_from_action(HIT[None], action[None], 2.0, PhysicsConfig())
    assert out.returned[0]
    assert np.linalg.norm(out.landing_point[0] - [2.0, 0.0]) < 0.05  # m
