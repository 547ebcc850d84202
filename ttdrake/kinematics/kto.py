"""Stroke segments from Drake's KinematicTrajectoryOptimization (KTO), beside Ruckig.

``KtoBackend`` has ``RuckigBackend``'s interface (``to_state``, ``to_rest``) and returns the
same ``JerkSpline`` segments, so ``JointTrajectory`` and the planner's checks take either.

Each segment is a cubic B-spline path r(s), s in [0, 1], with ``num_control_points`` control
points on a clamped uniform knot vector, and a duration T: q(t) = r(t / T), so
q' = r' / T and q'' = r'' / T^2.

- Fixed duration (``to_state`` with ``minimum_duration`` > 0, the segment to the hit): T is
  pinned (``AddDurationConstraint(T, T)``): the hit happens exactly at the hit time or the
  request is infeasible. With T known every constraint is linear in the control points:
  r(0), r'(0) = T qd0, r''(0) = T^2 qdd0 from the start state; r(1), r'(1), r''(1) from the
  target; position and velocity bounds on the control points (``AddPositionBounds``,
  ``AddVelocityBounds``; the B-spline convex hull makes them hold for all t); acceleration
  bounds T^2 [-qdd_max, qdd_max] on r'' at every knot (``AddPathAccelerationConstraint``): for a
  cubic, r'' is piecewise linear between the knots, so this bound is exact. The cost is the
  smoothness integral of r''(s)^2 over [0, 1] (exact for the piecewise-linear r''; it is
  T^3 times the integral of q''(t)^2 dt). A quadratic program: Drake's default solver for it is
  Clarabel.
- Free duration (``to_state`` without a minimum duration: the return to the ready pose;
  ``to_rest``: the follow-through, end position free, end velocity and acceleration zero):
  T is a decision variable, minimised (``AddDurationCost``) plus a small smoothness term;
  the velocity bounds stay linear in (r', T) but the acceleration bounds
  (``AddAccelerationBounds``, on the convex hull of the acceleration control points, exact
  for a cubic) are nonlinear, so Drake solves it with SNOPT, from a straight-line initial
  guess whose duration follows from the acceleration limits.

No jerk bound (Ruckig bounds jerk by ``QDDD_MAX``): the 4 ms checks bound position, velocity
and acceleration only, and a cubic's acceleration is continuous anyway.

The solved ``BsplineTrajectory`` q(t) is a piecewise cubic, so it is copied exactly into a
``JerkSpline`` (one interval per knot span: q, q', q'' at its start and the constant q''').
The Drake program and its solution are released at once. A solve that fails raises
``TrajectoryError`` with the solver's name and result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import BsplineBasis, KnotVectorType
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import Binding, LinearConstraint, MathematicalProgramResult, Solve
from pydrake.trajectories import BsplineTrajectory

from ttdrake.kinematics.robot import NUM_JOINTS, Q_MAX, Q_MIN, QD_MAX, QDD_MAX
from ttdrake.kinematics.trajectory import (
    JerkSpline,
    JointState,
    TrajectoryError,
    TrajectoryTooLong,
)

_ORDER = 4  # cubic B-spline: piecewise constant jerk, exactly a JerkSpline
_T_MIN, _T_MAX = 1e-3, 10.0  # s, duration bounds of a free-duration segment
_SMOOTH_WEIGHT_FREE = 1e-4  # s per unit of the smoothness integral, free-duration segments


def spline_from_bspline(traj: BsplineTrajectory) -> JerkSpline:
    """Exact ``JerkSpline`` copy of a cubic (order 4) ``BsplineTrajectory`` q(t) starting at 0."""
    if traj.basis().order() != _ORDER:
        raise ValueError(f"need a cubic B-spline (order 4), got order {traj.basis().order()}")
    if abs(traj.start_time()) > 1e-12:
        raise ValueError("the B-spline must start at t = 0")
    knots = np.unique(np.asarray(traj.basis().knots(), float))
    left, mid = knots[:-1], 0.5 * (knots[:-1] + knots[1:])
    qd, qdd, qddd = (traj.MakeDerivative(k) for k in (1, 2, 3))
    p = np.asarray(traj.vector_values(left)).T
    v = np.asarray(qd.vector_values(left)).T
    a = np.asarray(qdd.vector_values(left)).T
    j = np.asarray(qddd.vector_values(mid)).T
    t_end = knots[-1:]
    end = JointState(
        np.asarray(traj.vector_values(t_end))[:, 0],
        np.asarray(qd.vector_values(t_end))[:, 0],
        np.asarray(qdd.vector_values(t_end))[:, 0],
    )
    return JerkSpline(knots - knots[0], p, v, a, j, end)


class KtoBackend:
    """KTO segments with the KR6 limits (scaled by ``limit_scale``); see the module docstring.

    Holds only numpy data (limits and the basis matrices of the cost); each call builds its
    Drake program and lets it go.
    """

    def __init__(
        self,
        num_control_points: int = 16,
        free_control_points: int = 8,
        q_min: np.ndarray | None = None,
        q_max: np.ndarray | None = None,
        qd_max: np.ndarray | None = None,
        qdd_max: np.ndarray | None = None,
        limit_scale: float = 0.98,
    ) -> None:
        """``num_control_points`` for a fixed-duration segment (the stroke to the hit),
        ``free_control_points`` for a free-duration one (follow-through, return; fewer, since
        SNOPT's time grows with them); each >= 6 (three are fixed at each end).
        ``limit_scale`` plans slightly inside the velocity and acceleration limits (the 4 ms
        command steps). Limits left None are the KR6's (``kinematics.kr6``)."""
        if min(num_control_points, free_control_points) < 6:
            raise ValueError("a KTO segment needs at least 6 control points")
        self.num_control_points = int(num_control_points)
        self.free_control_points = int(free_control_points)
        self.q_min = np.asarray(Q_MIN if q_min is None else q_min, float)
        self.q_max = np.asarray(Q_MAX if q_max is None else q_max, float)
        self.qd_max = np.asarray(QD_MAX if qd_max is None else qd_max, float) * limit_scale
        self.qdd_max = np.asarray(QDD_MAX if qdd_max is None else qdd_max, float) * limit_scale
        self._bases = {
            n: _BasisData.of(n) for n in {self.num_control_points, self.free_control_points}
        }

    def _program(self, n: int, duration: float) -> KinematicTrajectoryOptimization:
        """Program on n control points with the position and velocity bounds (any T)."""
        kto = KinematicTrajectoryOptimization(NUM_JOINTS, n, _ORDER, duration)
        kto.AddPositionBounds(self.q_min, self.q_max)
        kto.AddVelocityBounds(-self.qd_max, self.qd_max)
        return kto

    def _add_smoothness(self, kto: KinematicTrajectoryOptimization, weight: float) -> None:
        """weight times the integral of |r''(s)|^2 over [0, 1] (convex quadratic)."""
        prog = kto.get_mutable_prog()
        cps = kto.control_points()
        H = weight * self._bases[kto.num_control_points()].hessian
        zeros = np.zeros(kto.num_control_points())
        for joint in range(NUM_JOINTS):
            prog.AddQuadraticCost(H, zeros, cps[joint], True)

    @staticmethod
    def _solve(kto: KinematicTrajectoryOptimization, what: str) -> JerkSpline:
        result: MathematicalProgramResult = Solve(kto.prog())
        if not result.is_success():
            raise TrajectoryError(
                f"KTO {what} ({result.get_solver_id().name()}): {result.get_solution_result().name}"
            )
        spline = spline_from_bspline(kto.ReconstructTrajectory(result))
        del kto, result
        return spline

    def _fixed(self, start: JointState, target: JointState, T: float) -> JerkSpline:
        """Segment of exactly T seconds from start to target (a QP)."""
        kto = self._program(self.num_control_points, T)
        kto.AddDurationConstraint(T, T)
        for s, state in ((0.0, start), (1.0, target)):
            q, qd, qdd = (np.asarray(x, float) for x in (state.q, state.qd, state.qdd))
            kto.AddPathPositionConstraint(q, q, s)
            kto.AddPathVelocityConstraint(T * qd, T * qd, s)
            kto.AddPathAccelerationConstraint(T * T * qdd, T * T * qdd, s)
        for s in self._bases[self.num_control_points].knots:
            kto.AddPathAccelerationConstraint(-T * T * self.qdd_max, T * T * self.qdd_max, s)
        self._add_smoothness(kto, 1.0)
        return self._solve(kto, f"in exactly {T:.3f} s")

    def _free(self, start: JointState, q_end: np.ndarray | None) -> JerkSpline:
        """Shortest segment from start to rest at ``q_end`` (anywhere if None; SNOPT)."""
        q0, qd0, qdd0 = (np.asarray(x, float) for x in (start.q, start.qd, start.qdd))
        # Initial guess: brake every joint at 2/3 of its limit, or cover the distance with a
        # triangular profile at 2/3 of the limit, whichever takes longer.
        T0 = float(np.max(1.5 * np.abs(qd0) / self.qdd_max))
        q_goal = q0 + 0.5 * qd0 * T0 if q_end is None else np.asarray(q_end, float)
        T0 = max(T0, float(np.max(2.0 * np.sqrt(1.5 * np.abs(q_goal - q0) / self.qdd_max))), 0.02)
        n = self.free_control_points
        kto = self._program(n, T0)
        kto.AddDurationConstraint(_T_MIN, _T_MAX)
        kto.AddAccelerationBounds(-self.qdd_max, self.qdd_max)
        zero = np.zeros(NUM_JOINTS)
        kto.AddPathPositionConstraint(q0, q0, 0.0)
        qd_start = LinearConstraint(np.eye(NUM_JOINTS), qd0, qd0)  # q'(0) = qd0: r'(0) = T qd0
        kto.AddVelocityConstraintAtNormalizedTime(
            Binding[LinearConstraint](qd_start, kto.qdot()), 0.0
        )
        prog = kto.get_mutable_prog()
        if np.any(qdd0 != 0.0):  # r''(0) = T^2 qdd0, nonlinear in T
            T, cps = kto.duration(), kto.control_points()
            for joint in range(NUM_JOINTS):
                prog.AddConstraint(
                    self._bases[n].accel_at_start @ cps[joint] == T * T * qdd0[joint]
                )
        else:
            kto.AddPathAccelerationConstraint(zero, zero, 0.0)
        if q_end is not None:
            kto.AddPathPositionConstraint(q_goal, q_goal, 1.0)
        kto.AddPathVelocityConstraint(zero, zero, 1.0)
        kto.AddPathAccelerationConstraint(zero, zero, 1.0)
        kto.AddDurationCost(1.0)
        self._add_smoothness(kto, _SMOOTH_WEIGHT_FREE)
        # Initial guess: control points evenly spaced on the straight line to the goal.
        guess = [(q0 + (q_goal - q0) * w)[:, None] for w in np.linspace(0.0, 1.0, n)]
        kto.SetInitialGuess(BsplineTrajectory(_basis(n, T0), guess))
        return self._solve(kto, "to rest" if q_end is None else "to the ready pose")

    def to_state(
        self,
        start: JointState,
        target: JointState,
        minimum_duration: float = 0.0,
        max_duration: float | None = None,
    ) -> JerkSpline:
        """Segment from start to target lasting exactly ``minimum_duration`` (s) when it is
        positive (the hit must be at the hit time), else the shortest one, ending at rest.
        Raises ``TrajectoryTooLong`` if the segment lasts more than ``max_duration`` (s)."""
        if minimum_duration > 0.0:
            spline = self._fixed(start, target, float(minimum_duration))
        else:
            if np.any(np.asarray(target.qd) != 0.0) or np.any(np.asarray(target.qdd) != 0.0):
                raise ValueError("a free-duration KTO segment ends at rest")
            spline = self._free(start, np.asarray(target.q, float))
        if max_duration is not None and spline.duration > max_duration:
            raise TrajectoryTooLong(spline.duration, max_duration)
        return spline

    def to_rest(self, start: JointState) -> JerkSpline:
        """Shortest segment that brings every joint to rest (end position free)."""
        return self._free(start, None)


@dataclass(frozen=True)
class _BasisData:
    """What the programs need of the path's basis on n control points (s in [0, 1])."""

    knots: np.ndarray  # distinct knots s_k
    hessian: np.ndarray  # (n, n): 0.5 x^T H x = integral of r''(s)^2 ds for one joint
    accel_at_start: np.ndarray  # (n,): r''(0) = accel_at_start @ control points

    @staticmethod
    def of(n: int) -> _BasisData:
        basis = BsplineBasis(_ORDER, n, KnotVectorType.kClampedUniform, 0.0, 1.0)
        knots = np.unique(np.asarray(basis.knots(), float))
        traj = BsplineTrajectory(basis, [np.zeros((1, 1))] * n)
        # r''(s_k) = M @ control points; r'' is linear between knots, so the integral of
        # r''^2 is a^T G a with a = M x and G the Gram matrix of the hat functions.
        M = np.vstack([np.asarray(traj.EvaluateLinearInControlPoints(s, 2)) for s in knots])
        h = np.diff(knots)
        G = np.diag(np.concatenate([h, [0.0]]) / 3.0 + np.concatenate([[0.0], h]) / 3.0)
        G += np.diag(h / 6.0, 1) + np.diag(h / 6.0, -1)
        return _BasisData(knots, 2.0 * M.T @ G @ M, M[0])


def _basis(num_control_points: int, duration: float) -> BsplineBasis:
    """Clamped uniform cubic basis on [0, duration] (the KTO path's basis, stretched)."""
    return BsplineBasis(_ORDER, num_control_points, KnotVectorType.kClampedUniform, 0.0, duration)
