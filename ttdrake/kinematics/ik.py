"""Inverse kinematics for a racket pose (Drake InverseKinematics), and the hit joint velocity.

The racket pose X_TR is imposed as constraints (position within ``position_tolerance`` per axis,
orientation within ``orientation_tolerance``), the joint limits (less a margin) as bounds, and a
small cost keeps q near the warm start. The warm start is the closed-form solution
(``analytic_ik``) on the branch nearest the reference configuration (the last hit
configuration or the arm's current angles), so the arm keeps its elbow-up configuration and
Drake's solver only polishes (one or two iterations). Without a closed-form candidate inside the
limits the reference itself seeds the solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, Solve, SolverOptions

from ttdrake.kinematics.analytic_ik import inverse_within_limits
from ttdrake.kinematics.robot import Q_MAX, Q_MIN, Q_READY, QD_MAX, QDD_MAX, RobotModel


@dataclass(frozen=True)
class IkResult:
    """Outcome of one IK solve: joint angles q (rad) or a reason why there are none."""

    success: bool
    q: np.ndarray
    position_error: float  # m, |p_TR(q) - p_TR desired|
    orientation_error: float  # rad, angle of R_TR(q)^T R_TR desired
    reason: str = ""


class RacketIk:
    """Warm-started Drake IK for the racket frame R of a ``RobotModel``."""

    def __init__(
        self,
        model: RobotModel,
        q_nominal: np.ndarray | None = None,
        position_tolerance: float = 1e-5,
        orientation_tolerance: float = 1e-5,
        joint_margin: float = np.deg2rad(2.0),
    ) -> None:
        """``joint_margin`` (rad) keeps the hit configuration away from the position limits so
        that the follow-through has room to decelerate. ``q_nominal`` (None: the ready pose)
        seeds the solver where nothing better is known."""
        self.model = model
        self.q_nominal = np.asarray(Q_READY if q_nominal is None else q_nominal, dtype=float)
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.q_lower = Q_MIN + joint_margin
        self.q_upper = Q_MAX - joint_margin
        self._solver = SnoptSolver()
        self._options = SolverOptions()
        self._options.SetOption(self._solver.solver_id(), "Major optimality tolerance", 1e-6)
        # A pose with no closed-form solution inside the limits is usually out of reach: bound
        # the time SNOPT spends proving it.
        self._options.SetOption(self._solver.solver_id(), "Major iterations limit", 50)
        X_6R = model.plant.CalcRelativeTransform(model.plant_context, model.frame_6, model.frame_R)
        self._X_R6 = X_6R.inverse()
        self._X_KT = model.X_TK.inverse()
        # Joint-space distance weights for choosing a branch: a joint with a low acceleration
        # limit costs more per radian (it takes longer to move).
        self._branch_weights = 1.0 / np.sqrt(QDD_MAX)

    def closed_form(self, X_TR: RigidTransform, q_ref: np.ndarray) -> np.ndarray | None:
        """Closed-form solution inside the (margined) limits nearest q_ref, or None."""
        X_K6 = self._X_KT.multiply(X_TR).multiply(self._X_R6)
        candidates = inverse_within_limits(
            X_K6.rotation().matrix(), X_K6.translation(), self.q_lower, self.q_upper
        )
        if len(candidates) == 0:
            return None
        d = np.linalg.norm((candidates - q_ref) * self._branch_weights, axis=1)
        return candidates[int(np.argmin(d))].copy()

    def solve(
        self, X_TR: RigidTransform, q_guess: np.ndarray | None = None, polish: bool = True
    ) -> IkResult:
        """Joint angles that put the racket at X_TR, near ``q_guess`` (rad; default nominal).

        ``polish=False`` returns the closed-form solution (exact to round-off) without calling
        Drake's solver, which then runs only when the closed form has no solution inside the
        limits (seeded with the reference configuration).
        """
        q_ref = self.q_nominal if q_guess is None else np.asarray(q_guess, dtype=float)
        seed = self.closed_form(X_TR, q_ref)
        if seed is not None and not polish:
            return self._result(X_TR, seed, True, "")
        result = self._solve_once(X_TR, q_ref if seed is None else seed)
        if not result.success and seed is not None:  # the closed form is exact: keep it
            return self._result(X_TR, seed, True, "")
        return result

    def _result(self, X_TR: RigidTransform, q: np.ndarray, solved: bool, why: str) -> IkResult:
        X_actual = self.model.X_TR(q)
        pos_err = float(np.linalg.norm(X_actual.translation() - X_TR.translation()))
        R_err = X_actual.rotation().inverse().multiply(X_TR.rotation())
        ang_err = float(abs(R_err.ToAngleAxis().angle()))
        ok = (
            solved
            and pos_err <= 2.0 * np.sqrt(3.0) * self.position_tolerance
            and ang_err <= 2.0 * self.orientation_tolerance
            and bool(np.all(q >= self.q_lower - 1e-9) and np.all(q <= self.q_upper + 1e-9))
        )
        reason = "" if ok else (why or f"IK missed the pose by {pos_err:.3g} m, {ang_err:.3g} rad")
        return IkResult(ok, q, pos_err, ang_err, reason)

    def _solve_once(self, X_TR: RigidTransform, q_guess: np.ndarray) -> IkResult:
        plant = self.model.plant
        ik = InverseKinematics(plant, self.model.plant_context, with_joint_limits=False)
        q_var = ik.q()
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(self.q_lower, self.q_upper, q_var)
        p = X_TR.translation()
        tol = self.position_tolerance
        ik.AddPositionConstraint(
            self.model.frame_R, np.zeros(3), plant.world_frame(), p - tol, p + tol
        )
        ik.AddOrientationConstraint(
            plant.world_frame(),
            X_TR.rotation(),
            self.model.frame_R,
            RotationMatrix(),
            self.orientation_tolerance,
        )
        guess = np.clip(q_guess, self.q_lower, self.q_upper)
        # Small posture cost: stay near the warm start (the chosen branch).
        prog.AddQuadraticErrorCost(1e-3 * np.eye(len(guess)), guess, q_var)
        result = Solve(prog, guess, self._options)
        q = result.GetSolution(q_var)
        why = "" if result.is_success() else f"IK failed ({result.get_solution_result().name})"
        return self._result(X_TR, q, result.is_success(), why)


def hit_joint_velocity_with_normal_spin(
    model: RobotModel,
    q: np.ndarray,
    V_TR: np.ndarray,
    n_T: np.ndarray,
    max_spin: float,
    samples: int = 61,
) -> tuple[np.ndarray, float]:
    """Hit joint velocity that also lets the racket spin about its face normal n_T.

    The paper fixes the racket's orientation and linear velocity at the hit. A spin w_n about
    the normal keeps both: it moves every point of the blade within the blade's plane
    (w_n n x r is perpendicular to n for r in the face), so the face's normal velocity, all the
    paper's racket bounce uses, is the same over the whole blade, and the normal does not turn.
    The spin is one free direction of the 6 x 6 problem: qd = J^-1 (w_n n, v_TR). Choose w_n in
    [-max_spin, max_spin] (rad/s) to minimise the largest |qd_j| / qdd_max_j, the time joint j
    needs to build its speed (A2, with its low acceleration limit, profits most), among the
    choices inside the velocity limits if there are any. Returns (qd rad/s, w_n rad/s).
    """
    J = model.J_TR(q)
    V = np.asarray(V_TR, dtype=float)
    qd0 = np.linalg.solve(J, V)
    if max_spin <= 0.0:
        return qd0, 0.0
    z = np.linalg.solve(J, np.concatenate([np.asarray(n_T, float), np.zeros(3)]))
    spins = np.linspace(-max_spin, max_spin, samples)
    QD = qd0[None] + spins[:, None] * z[None]
    cost = np.max(np.abs(QD) / QDD_MAX, axis=1)
    within = np.all(np.abs(QD) <= 0.98 * QD_MAX, axis=1)
    if within.any():
        cost = np.where(within, cost, np.inf)
    k = int(np.argmin(cost))
    return QD[k], float(spins[k])


def hit_joint_velocity(model: RobotModel, q: np.ndarray, V_TR: np.ndarray) -> np.ndarray:
    """Joint velocity (rad/s) that gives the racket the spatial velocity V_TR at q.

    V_TR = (w_TR, v_TR) stacked, rad/s and m/s in T; the pseudo-inverse of the 6 x 6 Jacobian
    (the exact inverse away from singularities, least squares near them).
    """
    J = model.J_TR(q)
    return np.linalg.pinv(J, rcond=1e-6) @ np.asarray(V_TR, dtype=float)
