"""The knee rows of the core at any one reference sample, folded per load case once (pure numpy).

:class:`.knee_dynamics.MeasuredKneeDynamics` folds the core's equations per load case and per
tick of a fixed grid. A simulated wearer walks at a cadence of their own, so its reference row
is a fresh one at each step (interpolated on a phase grid and time-scaled): there the rows came
from three to five evaluations of the vectorised core (:func:`orthosis_ros.sim.plant.
knee_rows_rolling`, ~0.5-1.5 ms a step). :class:`SampleKneeDynamics` keeps the per-case
matrices and builds the one row's constants per step (a few 9 x 8 products), then takes the
rows by the same folded equations (:meth:`.knee_dynamics.MeasuredKneeDynamics.knee_rows`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .body import SEGMENTS, BodyModel
from .kinematics import build_chain
from .knee_dynamics import _ANGLE_OFFSET, MeasuredKneeDynamics, _shared, _world_map
from .reference import KNEE_INDEX

__all__ = ["SampleKneeDynamics"]

_K0, _K1 = (int(i) for i in KNEE_INDEX)


class SampleKneeDynamics(MeasuredKneeDynamics):
    """Knee rows ``tau_K = A q''_K + c`` at one reference sample with rollover contact and the
    measured knees, as :func:`orthosis_ros.sim.plant.knee_rows_rolling` gives them.

    The sample's state is the reference row with both knees' angle and rate replaced by the
    measured ones. Single support solves both knees; double support the loaded foot's knee
    (the rear one while it carries half or more of the load, then the front one, with the
    kinematics rooted at the front toe, which keeps its reference motion: ``root_at_load`` of
    :class:`.knee_dynamics.MeasuredKneeDynamics`). With smooth load sharing the feet's
    centre-of-pressure couple is taken at the row's accelerations, in ``c`` only
    (``couple_slope=False``): ``A`` is the inertia's.

    Notes
    -----
    One row of :meth:`.knee_dynamics.MeasuredKneeDynamics._build_rows` and
    :meth:`~.knee_dynamics.MeasuredKneeDynamics._fold_rows`, built per call into the one slot
    that :meth:`~.knee_dynamics.MeasuredKneeDynamics.knee_rows` reads: ``theta = A q + b`` of
    the root's tree plus the root toe's angle, its rate and acceleration likewise, the root
    tip's acceleration weighting the constant columns, the shares weighting the two trees'
    folds. The front toe's reference motion (front-rooted rows) comes from the rear-rooted
    tree's coefficients of that toe's tip: ``r = sum_s a_s u_s + b_s n_s`` and its derivatives
    (as :func:`.kinematics.forward_kinematics`).
    """

    def __init__(self, body: BodyModel) -> None:
        self._build_cases(body)
        nseg = len(SEGMENTS)
        self._signs, self._front_world, self._tip = {}, {}, {}
        for right in (True, False):
            rear, front = ("right", "left") if right else ("left", "right")
            # rear knee: -sign C; front knee: +sign C (as MeasuredKneeDynamics' couple)
            sgn_rear = build_chain(body, rear).sign[KNEE_INDEX]
            sgn_front = build_chain(body, front).sign[KNEE_INDEX]
            self._signs[right] = np.where(np.arange(2) == (0 if right else 1), -sgn_rear,
                                          sgn_front)
            tree, front_tree = self._trees[right]
            self._front_world[right] = _world_map(front_tree)
            coef = tree.coef[f"{front}_tip"]  # (9, 2) from the rear toe tip
            self._tip[right] = (coef[:, 0].copy(), coef[:, 1].copy(),
                                SEGMENTS.index(f"{front}_toe"))
        self._couple = {}
        self._rows = [None]
        self._qdd_knee = [None]
        self._fast = [None]
        self._base_lin = np.zeros((1, 2))
        self._root_y = np.zeros(1)
        self._nseg = nseg

    def knee_rows_at(self, q: NDArray, qd: NDArray, qdd: NDArray, base: tuple, root: NDArray,
                     stance_right: bool, double: bool, share: float | None,
                     patches: NDArray | None, knee_q_rad, knee_qd_rad_s
                     ) -> tuple[NDArray, NDArray, tuple[bool, bool]]:
        """``A`` (2, 2), ``c`` (2,) and which knees the rows solve, at one sample.

        Parameters
        ----------
        q, qd, qdd : (8,) the reference joint angles (rad), rates (rad/s) and accelerations
            (rad/s^2), :data:`.kinematics.JOINTS` order (the knees' are the reference ones).
        base : the root toe's motion ``(angle, rate, acc, vel (2,), acc_xy (2,))`` (rad, rad/s,
            rad/s^2, m/s, m/s^2), :class:`.gait.BaseMotion` of one sample.
        root : (2,) the root toe tip in the world (m).
        stance_right, double : the root foot and the load case.
        share : the rear foot's share of the load (smooth sharing), or None (equal split).
        patches : (2, 2) the rear and front foot's contact with the floor, world x (m), or
            None.
        knee_q_rad, knee_qd_rad_s : (2,) the measured knees.
        """
        sr, double = bool(stance_right), bool(double)
        smooth = double and share is not None
        front = smooth and share < 0.5
        b_angle, b_rate, b_acc, b_vel, b_lin = base
        if front:
            b_angle, b_rate, b_acc, b_lin, root = self._front_toe(q, qd, qdd, base, root, sr)
        kind = "front" if front else ("smooth" if smooth else double)
        key = (sr, kind)
        tree = self._cases[key][5]
        big, d2, T, M, D = self._folded[key]
        theta0 = tree.A @ q + tree.b - D @ q[KNEE_INDEX] + b_angle
        omega0 = tree.A @ qd - D @ qd[KNEE_INDEX] + b_rate
        alpha = tree.A @ qdd + b_acc
        qdd_k = qdd[KNEE_INDEX]
        base_vec = np.concatenate((np.tile(theta0, 4) + _ANGLE_OFFSET, omega0, omega0))
        alpha2 = np.concatenate((alpha, alpha))
        if _shared(kind):
            weights = np.array([share, 1.0 - share])
            e0 = weights[0] * (alpha @ M[0].T) + weights[1] * (alpha @ M[1].T)
            e12 = weights[0] * (M[0] @ D) + weights[1] * (M[1] @ D)
        else:
            weights = None
            e0, e12 = alpha @ M[0].T, M[0] @ D
        alpha2c = alpha2 - qdd_k @ d2.T
        e0c = e0 - e12 @ qdd_k
        gvec = np.array((1.0, float(b_lin[0]), float(b_lin[1])))
        self._fast[0] = (base_vec, big, alpha2c, d2, T, weights, e0c, e12, alpha2, e0, gvec)
        self._rows[0] = (None, None, alpha, None, None, None, None, D, None)
        self._qdd_knee[0] = (float(qdd_k[0]), float(qdd_k[1]))
        self._base_lin[0] = b_lin
        self._root_y[0] = root[1]
        if smooth:
            world = self._front_world[sr] if front else self._world[sr]
            self._couple[0] = (float(share), np.asarray(patches, dtype=float) - root[0],
                               self._signs[sr], world)
        else:
            self._couple.clear()
        A, c = self.knee_rows(0, knee_q_rad, knee_qd_rad_s, couple_slope=False)
        if not double:
            return A, c, (True, True)
        solved_right = sr != front  # the loaded foot's knee
        return A, c, (solved_right, not solved_right)

    def _front_toe(self, q, qd, qdd, base, root, sr: bool):
        """The front toe's angle, rate, acceleration and its tip's acceleration and position
        on the reference row (the rear-rooted tree's kinematics)."""
        b_angle, b_rate, b_acc, b_vel, b_lin = base
        tree = self._trees[sr][0]
        theta = tree.A @ q + tree.b + b_angle
        omega = tree.A @ qd + b_rate
        alpha = tree.A @ qdd + b_acc
        a, b, toe = self._tip[sr]
        cs, sn = np.cos(theta), np.sin(theta)
        w2 = omega * omega
        # position: (cos, sin); acceleration: (-alpha sin - w^2 cos, alpha cos - w^2 sin)
        ca, sa = -alpha * sn - w2 * cs, alpha * cs - w2 * sn
        pos = np.array((cs @ a - sn @ b, sn @ a + cs @ b)) + root
        acc = np.array((ca @ a - sa @ b, sa @ a + ca @ b)) + b_lin
        return float(theta[toe]), float(omega[toe]), float(alpha[toe]), acc, pos
