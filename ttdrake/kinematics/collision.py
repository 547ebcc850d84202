"""Fast collision screening of many arm configurations, exact where it matters.

Drake's SceneGraph query costs tens of microseconds per configuration; a stroke has about 500
command samples. ``CollisionScreen`` proves most samples clear with a conservative bound and
sends only the rest to SceneGraph:

- every collision geometry of the arm and the racket (capsules, cylinders, the blade ellipsoid)
  is covered by a few spheres (each point of the geometry lies inside one of them), fixed in its
  body frame;
- the fixed geometry (base, pedestal, table top, net, legs, floor) stays as exact boxes;
- the body poses of all samples come from the compiled kernel's chain of the joint table
  (``kinematics.kr6``, the one the plant's URDF joints are written from; taken when the screen
  is built and checked against the plant then);
- for each pair of geometries SceneGraph would test (its collision candidates: the same filters),
  the distance between the covers is a lower bound on the true distance. A sample whose bound is
  positive for every pair is collision free; any other sample is checked by SceneGraph itself.

So the verdict on every sample is SceneGraph's (the screen only skips samples it proves clear).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Sphere

from ttdrake.kinematics.kr6 import JOINT_AXES, JOINT_ORIGINS, link_frames
from ttdrake.kinematics.robot import RobotModel

MOVING_BODIES = ("link_1", "link_2", "link_3", "link_4", "link_5", "link_6", "racket")
_SPHERE_STEP = 0.04  # m, largest spacing of cover spheres along a geometry


def body_poses_K(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of link_1 .. link_6 and the racket link in the base frame K for joint angles q
    (N, 6): rotations (N, 7, 3, 3) and origins (N, 7, 3), from the one joint table
    (``kr6.link_frames``). The racket's entry is the flange's: the screen writes the racket's
    covers in the flange frame 6 (through the plant's weld X_6H, the description's mount)."""
    q = np.atleast_2d(np.asarray(q, float))
    R = np.empty((len(q), 7, 3, 3))
    p = np.empty((len(q), 7, 3))
    for n, qn in enumerate(q):
        p[n, :6], R[n, :6] = link_frames(qn)
    R[:, 6], p[:, 6] = R[:, 5], p[:, 5]
    return R, p


def axis_codes(axes: np.ndarray) -> np.ndarray:
    """The compiled kernel's code of each joint axis (0: -z, 1: +y, 2: -x, the KR6's); a
    ValueError for another axis (the kernel's rotations are written out for these three)."""
    known = {(0.0, 0.0, -1.0): 0, (0.0, 1.0, 0.0): 1, (-1.0, 0.0, 0.0): 2}
    codes = []
    for axis in np.asarray(axes, float):
        key = tuple(float(a) for a in axis)
        if key not in known:
            raise ValueError(f"the collision screen handles joint axes -z, +y and -x, got {key}")
        codes.append(known[key])
    return np.array(codes, dtype=np.int64)


def cover_capsules(shape, X_BG: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Capsules (segment end a, end b in the body frame, radius) whose union contains the shape
    posed at X_BG (4 x 4): a capsule or cylinder is inside the capsule on its own axis; the
    blade's thin ellipsoid is inside three capsules along strips of its width."""
    if isinstance(shape, Capsule | Cylinder):
        h = shape.length() / 2.0
        local = [(np.array([0.0, 0.0, -h]), np.array([0.0, 0.0, h]), shape.radius())]
    elif isinstance(shape, Sphere):
        local = [(np.zeros(3), np.zeros(3), shape.radius())]
    elif isinstance(shape, Ellipsoid):
        a, b, c = shape.a(), shape.b(), shape.c()
        # Thin along x (the blade), three strips across y, each a capsule along z whose radius
        # covers the strip's half-width and the thickness.
        w = 2.0 * b / 3.0
        r = float(np.hypot(a, w / 2.0))
        local = []
        for y in (-w, 0.0, w):
            inner = max(abs(y) - w / 2.0, 0.0)
            zmax = c * np.sqrt(max(1.0 - (inner / b) ** 2, 0.0))
            local.append((np.array([0.0, y, -zmax]), np.array([0.0, y, zmax]), r))
    else:
        raise TypeError(f"no capsule cover for {type(shape).__name__}")
    R, t = X_BG[:3, :3], X_BG[:3, 3]
    return [(R @ e0 + t, R @ e1 + t, r) for e0, e1, r in local]


class CollisionScreen:
    """Which of many configurations need an exact SceneGraph query (see the module doc)."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        plant, inspector = model.plant, model.query_object(np.zeros(6)).inspector()
        moving = {plant.GetBodyByName(n).index(): i for i, n in enumerate(MOVING_BODIES)}
        self._X_TK = model.X_TK.GetAsMatrix4()
        # the racket link H in the flange frame: the weld at the description's mount
        racket = plant.GetBodyByName("racket")
        self._X_6H = (
            racket.body_frame()
            .CalcPose(model.plant_context, plant.GetFrameByName("link_6"))
            .GetAsMatrix4()
        )
        # the joint table when the screen is built (the model was loaded from it: _check_fk)
        self._offsets = np.array(JOINT_ORIGINS, dtype=float)
        caps_of: dict = {}  # geometry id -> indices into the capsule arrays
        cap_a, cap_b, cap_r, cap_body = [], [], [], []
        boxes = {}  # geometry id -> (R_TG, p_TG, half extents)
        for gid in inspector.GetAllGeometryIds():
            if inspector.GetProximityProperties(gid) is None:
                continue
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            shape = inspector.GetShape(gid)
            X_BG = inspector.GetPoseInFrame(gid).GetAsMatrix4()
            if body.index() in moving:
                if body.index() == racket.index():
                    X_BG = self._X_6H @ X_BG  # the racket's covers ride on the flange frame
                caps = cover_capsules(shape, X_BG)
                caps_of[gid] = np.arange(len(cap_r), len(cap_r) + len(caps))
                for e0, e1, r in caps:
                    cap_a.append(e0)
                    cap_b.append(e1)
                    cap_r.append(r)
                    cap_body.append(moving[body.index()])
            else:
                if not isinstance(shape, Box):
                    raise TypeError(f"fixed geometry {inspector.GetName(gid)} is not a box")
                X_TG = body.EvalPoseInWorld(model.plant_context).GetAsMatrix4() @ X_BG
                half = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
                boxes[gid] = (X_TG[:3, :3], X_TG[:3, 3], half)
        self._cap_a, self._cap_b = np.array(cap_a), np.array(cap_b)
        self._cap_r, self._cap_body = np.array(cap_r), np.array(cap_body, dtype=np.int64)
        # Sphere covers of the capsules, for the boxes: k + 1 centres on the segment (both ends
        # included) at most _SPHERE_STEP apart, radius hypot(r, length / 2k).
        lengths = np.linalg.norm(self._cap_b - self._cap_a, axis=1)
        self._cap_k = np.maximum(np.ceil(lengths / _SPHERE_STEP), 1).astype(np.int64)
        box_list = list(boxes)
        cc, cb = [], []
        for a, b in inspector.GetCollisionCandidates():
            if a in caps_of and b in caps_of:
                cc.extend((i, j) for i in caps_of[a] for j in caps_of[b])
            elif a in caps_of or b in caps_of:
                g, box = (a, b) if a in caps_of else (b, a)
                cb.extend((i, box_list.index(box)) for i in caps_of[g])
            # Two fixed geometries never move relative to each other: no pair to screen.
        self._cc = np.array(cc, np.int64).reshape(-1, 2)
        self._cb = np.array(cb, np.int64).reshape(-1, 2)
        self._box_R = np.array([boxes[g][0] for g in box_list])
        self._box_p = np.array([boxes[g][1] for g in box_list])
        self._box_h = np.array([boxes[g][2] for g in box_list])
        self._work = _work(len(self._cap_r))
        self.reach = self._reach()
        # The kernels' arguments after q: the base pose, the covers, the pairs, the boxes.
        self._scene = (
            self._X_TK[:3, :3].copy(),
            self._X_TK[:3, 3].copy(),
            self._offsets,
            axis_codes(JOINT_AXES),
            self._cap_a,
            self._cap_b,
            self._cap_r,
            self._cap_body,
            self._cap_k,
            self._cc,
            self._cb,
            self._box_R,
            self._box_p,
            self._box_h,
            self._work,
        )
        self._check_fk()

    def _reach(self) -> np.ndarray:
        """reach[j] (m): an upper bound, in every configuration, on the distance from joint j's
        origin (a point on its axis) to any point of the covers it moves, so that turning joint
        j by dq moves no such point by more than |dq| reach[j]. By the triangle inequality: the
        joint offsets out to the cover's body (their lengths, whatever the rotations), plus the
        cover's farthest end from that body's origin, plus its radius."""
        offsets = np.linalg.norm(self._offsets, axis=1)
        ends = np.maximum(np.linalg.norm(self._cap_a, axis=1), np.linalg.norm(self._cap_b, axis=1))
        reach = np.zeros(6)
        for j in range(6):
            for c in np.flatnonzero(self._cap_body >= j):
                body = min(int(self._cap_body[c]), 5)  # the racket rides on link_6's frame
                chain = float(np.sum(offsets[j + 1 : body + 1]))
                reach[j] = max(reach[j], chain + ends[c] + self._cap_r[c])
        return reach

    def _check_fk(self) -> None:
        """The joint table's chain must match the plant (fails loudly if the URDF changes)."""
        q = np.array([0.3, -0.7, 1.1, 0.4, -0.9, 0.6])
        R, p = self._poses_T(q[None])
        for i, name in enumerate(MOVING_BODIES):
            X = self.model.X_TF(q, name).GetAsMatrix4()
            if name == "racket":
                X = X @ np.linalg.inv(self._X_6H)  # the flange pose the racket's covers use
            if not (np.allclose(X[:3, :3], R[0, i], atol=1e-9) and np.allclose(X[:3, 3], p[0, i])):
                raise RuntimeError(f"the joint table's chain disagrees with the plant at {name}")

    def _poses_T(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R_K, p_K = body_poses_K(q)
        R_TK, p_TK = self._X_TK[:3, :3], self._X_TK[:3, 3]
        return R_TK @ R_K, p_K @ R_TK.T + p_TK

    def lower_bound(self, q: np.ndarray) -> np.ndarray:
        """A lower bound (m) on the smallest distance over SceneGraph's candidate pairs, for each
        configuration of q (N, 6); a positive value proves that configuration collision free.

        Moving pairs: exact distances between the covering capsules. Against a fixed box: first
        one sphere around each capsule, then, where that cannot clear it, the capsule's spheres.
        """
        q = np.ascontiguousarray(np.atleast_2d(q), dtype=float)
        out = np.empty(len(q))
        _lower_bounds(q, *self._scene, out)
        return out

    def suspects_along(self, q: np.ndarray) -> np.ndarray:
        """Indices of the samples of a sequence of configurations q (N, 6), e.g. a trajectory's
        command samples, that this screen cannot prove clear. Like ``suspects``, but after a
        sample with clearance d it skips the samples that no cover point can have reached by
        moving less than d / 2 (``reach``): far fewer bounds to compute along a smooth stroke.
        """
        q = np.ascontiguousarray(np.atleast_2d(q), dtype=float)
        suspect = np.zeros(len(q), dtype=np.bool_)
        _suspects_along(q, *self._scene, self.reach, suspect)
        return np.flatnonzero(suspect)

    def first_collision(self, q: np.ndarray) -> int:
        """Index of the first configuration of q (N, 6) in collision (SceneGraph's verdict), or
        -1 if none is. SceneGraph is asked only where ``lower_bound`` is not positive."""
        suspects = np.flatnonzero(self.lower_bound(q) <= 0.0)
        for k in suspects:
            if self.model.has_collisions(q[k]):
                return int(k)
        return -1

    def suspects(self, q: np.ndarray) -> np.ndarray:
        """Indices of the configurations the bound cannot clear (for statistics)."""
        return np.flatnonzero(self.lower_bound(q) <= 0.0)


# ---- compiled kernel (numba): scalar code, no temporaries in the loop ----------------------------


@njit(cache=True)
def _seg_dist(ax, ay, az, bx, by, bz, cx, cy, cz, ex, ey, ez) -> float:
    """Distance between segments [a, b] and [c, e] (Ericson, Real-Time Collision Detection,
    5.1.9); a zero-length segment is a point."""
    d1x, d1y, d1z = bx - ax, by - ay, bz - az
    d2x, d2y, d2z = ex - cx, ey - cy, ez - cz
    rx, ry, rz = ax - cx, ay - cy, az - cz
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    tiny = 1e-12
    if a <= tiny and e <= tiny:
        s, t = 0.0, 0.0
    elif a <= tiny:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= tiny:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > tiny else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    wx = rx + s * d1x - t * d2x
    wy = ry + s * d1y - t * d2y
    wz = rz + s * d1z - t * d2z
    return math.sqrt(wx * wx + wy * wy + wz * wz)


@njit(cache=True)
def _box_dist(x, y, z, R, p, h) -> float:
    """Distance from the point (x, y, z) to a box (rotation R, centre p, half extents h); 0
    inside."""
    dx, dy, dz = x - p[0], y - p[1], z - p[2]
    acc = 0.0
    for k in range(3):
        o = abs(R[0, k] * dx + R[1, k] * dy + R[2, k] * dz) - h[k]
        if o > 0.0:
            acc += o * o
    return math.sqrt(acc)


@njit(cache=True)
def _bound_one(
    qn, R_TK, p_TK, offsets, axis, cap_a, cap_b, cap_r, cap_body, cap_k, cc, cb, box_R, box_p,
    box_h, work,
) -> tuple[float, float]:  # fmt: skip
    """The lower bounds for one configuration qn (6,): (over the pairs of moving covers, over
    the pairs of a moving cover and a fixed box); ``CollisionScreen.lower_bound`` is the
    smaller."""
    Rb, pb, A, B, R, Rn, p = work
    m = cap_a.shape[0]
    for r in range(3):
        p[r] = p_TK[r]
        for c in range(3):
            R[r, c] = R_TK[r, c]
    for i in range(6):
        for r in range(3):
            p[r] += R[r, 0] * offsets[i, 0] + R[r, 1] * offsets[i, 1] + R[r, 2] * offsets[i, 2]
        co, si = math.cos(qn[i]), math.sin(qn[i])
        ax = axis[i]
        for r in range(3):
            c0, c1, c2 = R[r, 0], R[r, 1], R[r, 2]
            if ax == 0:  # rotation about -z: columns 0, 1 mix
                Rn[r, 0] = c0 * co - c1 * si
                Rn[r, 1] = c0 * si + c1 * co
                Rn[r, 2] = c2
            elif ax == 1:  # about +y: columns 0, 2 mix
                Rn[r, 0] = c0 * co - c2 * si
                Rn[r, 1] = c1
                Rn[r, 2] = c0 * si + c2 * co
            else:  # about -x: columns 1, 2 mix
                Rn[r, 0] = c0
                Rn[r, 1] = c1 * co - c2 * si
                Rn[r, 2] = c1 * si + c2 * co
        for r in range(3):
            pb[i, r] = p[r]
            for c in range(3):
                R[r, c] = Rn[r, c]
                Rb[i, r, c] = Rn[r, c]
    for r in range(3):
        pb[6, r] = pb[5, r]
        for c in range(3):
            Rb[6, r, c] = Rb[5, r, c]
    for j in range(m):
        b = cap_body[j]
        for r in range(3):
            A[j, r] = (
                Rb[b, r, 0] * cap_a[j, 0]
                + Rb[b, r, 1] * cap_a[j, 1]
                + Rb[b, r, 2] * cap_a[j, 2]
                + pb[b, r]
            )
            B[j, r] = (
                Rb[b, r, 0] * cap_b[j, 0]
                + Rb[b, r, 1] * cap_b[j, 1]
                + Rb[b, r, 2] * cap_b[j, 2]
                + pb[b, r]
            )
    d_self = np.inf  # pairs of moving covers
    d_fixed = np.inf  # a moving cover and a fixed box
    for k in range(cc.shape[0]):
        i, j = cc[k, 0], cc[k, 1]
        dist = _seg_dist(
            A[i, 0], A[i, 1], A[i, 2], B[i, 0], B[i, 1], B[i, 2],
            A[j, 0], A[j, 1], A[j, 2], B[j, 0], B[j, 1], B[j, 2],
        )  # fmt: skip
        d_self = min(d_self, dist - cap_r[i] - cap_r[j])
    for k in range(cb.shape[0]):
        i, x = cb[k, 0], cb[k, 1]
        ux, uy, uz = B[i, 0] - A[i, 0], B[i, 1] - A[i, 1], B[i, 2] - A[i, 2]
        half = 0.5 * math.sqrt(ux * ux + uy * uy + uz * uz)
        d1 = _box_dist(
            A[i, 0] + 0.5 * ux, A[i, 1] + 0.5 * uy, A[i, 2] + 0.5 * uz,
            box_R[x], box_p[x], box_h[x],
        )  # fmt: skip
        d1 -= half + cap_r[i]
        if d1 > 0.0:
            d_fixed = min(d_fixed, d1)
            continue
        kk = cap_k[i]
        rad = math.hypot(cap_r[i], half / kk)
        for u in range(kk + 1):
            w = u / kk
            dist = _box_dist(
                A[i, 0] + w * ux, A[i, 1] + w * uy, A[i, 2] + w * uz,
                box_R[x], box_p[x], box_h[x],
            )  # fmt: skip
            d_fixed = min(d_fixed, dist - rad)
    return d_self, d_fixed


def _work(m: int) -> tuple:
    """Scratch arrays for ``_bound_one`` with m capsules."""
    return (
        np.empty((7, 3, 3)),
        np.empty((7, 3)),
        np.empty((m, 3)),
        np.empty((m, 3)),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty(3),
    )


@njit(cache=True)
def _lower_bounds(
    q, R_TK, p_TK, offsets, axis, cap_a, cap_b, cap_r, cap_body, cap_k, cc, cb, box_R, box_p,
    box_h, work, out,
):  # fmt: skip
    for n in range(q.shape[0]):
        d_self, d_fixed = _bound_one(
            q[n], R_TK, p_TK, offsets, axis, cap_a, cap_b, cap_r, cap_body, cap_k, cc, cb, box_R,
            box_p, box_h, work,
        )  # fmt: skip
        out[n] = min(d_self, d_fixed)


@njit(cache=True)
def _suspects_along(
    q, R_TK, p_TK, offsets, axis, cap_a, cap_b, cap_r, cap_body, cap_k, cc, cb, box_R, box_p,
    box_h, work, reach, suspect,
):  # fmt: skip
    """Conservative advancement along a sequence of configurations. After sample n, with
    clearances d_self (moving pairs) and d_fixed (against the fixed boxes) both positive, no
    point of the covers has moved by more than D = sum_j |q_m,j - q_n,j| reach_j at a later
    sample m; it is clear too if D < d_fixed and 2 D < d_self (both covers of a moving pair may
    have moved), and its bounds are not computed."""
    n = 0
    total = q.shape[0]
    while n < total:
        d_self, d_fixed = _bound_one(
            q[n], R_TK, p_TK, offsets, axis, cap_a, cap_b, cap_r, cap_body, cap_k, cc, cb, box_R,
            box_p, box_h, work,
        )  # fmt: skip
        if not (d_self > 0.0 and d_fixed > 0.0):
            suspect[n] = True
            n += 1
            continue
        m = n + 1
        while m < total:
            moved = 0.0
            for j in range(6):
                moved += abs(q[m, j] - q[n, j]) * reach[j]
            if moved >= d_fixed or 2.0 * moved >= d_self:
                break
            m += 1
        n = m
