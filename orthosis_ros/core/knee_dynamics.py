"""Knee torques of the core at a measured knee state (pure numpy): one sample, or one tick fast.

:func:`core_knee_torque` is the core on one sample; :class:`MeasuredKneeDynamics` folds the
core's equations per load case at start-up so a tick on a reference table's grid costs a dozen
fixed-size numpy operations. The controller's measured-state mode and the simulated plant's knee
rows both use it: it is physics of the model, below both.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .body import SEGMENTS, BodyModel
from .analysis import gait_samples
from .dynamics import centres_of_pressure, default_patches, inverse_dynamics, segment_inertia
from .gait import GaitSamples, GaitSpec
from .kinematics import build_chain, forward_kinematics
from .knee_batch import BatchedKneeRows
from .reference import KNEE_INDEX, KNEES, ReferenceTable

__all__ = ["core_knee_torque", "MeasuredKneeDynamics"]


def core_knee_torque(body: BodyModel, gait: GaitSpec, t_s: float,
                     knee_q_rad: NDArray | None = None, knee_qd_rad_s: NDArray | None = None
                     ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Core inverse dynamics on one sample: (q, qd, qdd) (8,) and the knee torques (2,).

    The reference gait at ``t_s``, with the knees' angle and rate replaced by the measured ones
    when given (the knee acceleration stays the reference one). With smooth load sharing the
    feet's centres of pressure stay on their reference footprints.

    Either contact model (:func:`.analysis.gait_samples`). With rollover contact the root toe
    keeps its reference motion on the floor (``GaitSamples.base``): the measured knees move the
    body above the stance foot, not the foot's contact with the floor, as with the paper's
    flat toe.
    """
    g = gait_samples(body, gait, t_s)
    q, qd = g.q.copy(), g.qd.copy()
    if knee_q_rad is not None:
        q[0, KNEE_INDEX] = knee_q_rad
    if knee_qd_rad_s is not None:
        qd[0, KNEE_INDEX] = knee_qd_rad_s
    kin = forward_kinematics(body, q, qd, g.qdd, g.stance_right, g.root, base=g.base)
    patches = g.foot_patches_x_m
    if g.rear_share is not None and patches is None:
        # the feet stay on their reference footprints whatever the measured knees do
        ref = forward_kinematics(body, g.q, g.qd, g.qdd, g.stance_right, g.root)
        patches = default_patches(body, ref, g.stance_right)
    dyn = inverse_dynamics(body, kin, g.stance_right, g.double_support, g.front_root,
                           rear_share=g.rear_share, foot_patches_x_m=patches)
    return q[0], qd[0], g.qdd[0], dyn.torque_nm[0, KNEE_INDEX]


class MeasuredKneeDynamics(BatchedKneeRows):
    """Knee torques of the core at a measured knee state, one tick at a time.

    The state is the reference row of tick ``k`` with both knees' angle and rate replaced by the
    measured ones (the knee accelerations stay the reference ones), as in
    :func:`core_knee_torque`. Per load case (right/left stance, single/double support) every
    constant of the core's equations is folded into one matrix at start-up, so a tick is a dozen
    fixed-size numpy operations (10-30 us, :meth:`_fold_rows`) instead of the core's ~2 ms on
    one sample.

    Notes
    -----
    The same equations as :func:`.dynamics.inverse_dynamics` (paper eq. 8): the world
    motion comes from the stance-rooted tree, ``theta = A q + b``; with ``P = -sin theta
    theta'' - cos theta theta'^2`` and ``R = cos theta theta'' - sin theta theta'^2`` the COM
    accelerations are ``c''_x = a P - b R``, ``c''_y = a R + b P`` (``a, b`` the tree's COM
    coefficients). Each chain (the tree in single support; each leg with half the HAT in double
    support) gives ``F_i = w_i m_i (c_i'' - g)``, ``U = a_c^T F_x + b_c^T F_y``,
    ``V = a_c^T F_y - b_c^T F_x``, ``Q = -sin theta U + cos theta V + w I theta''`` and
    ``tau = A_c^T Q``. ``[U; V]`` is affine in ``[P; R]``: that (18, 18) map per chain is the
    folded matrix.

    With rollover contact the root toe's reference motion adds to every segment's angle, rate
    and acceleration and its tip's acceleration to every COM's (folded into the constant per
    row). ``root_at_load`` (rollover with smooth sharing; the simulated plant): in double
    support once the front foot carries most of the load (rear share under 0.5) the state is
    parametrised from the front toe instead, which keeps its reference motion, so a change of
    the loaded front knee moves the body above it and not the unloaded rear leg (rooted at the
    rear toe, the rear knee's own inertia vanishes with its share). :attr:`front_rooted`
    marks those rows.
    """

    def __init__(self, body: BodyModel, table: ReferenceTable | GaitSamples, *,
                 root_at_load: bool = False) -> None:
        # any rows with q, qd, qdd (n, 8), stance_right and double_support (n,): the
        # controller's closed-loop table, or the plant's gait samples on the same grid; with
        # rollover contact also the root toe's motion (base), its tip (root) and the patches
        if table.stance_right is None or table.double_support is None:
            raise ValueError("table needs stance_right and double_support")
        self._build_cases(body)
        self._build_rows(body, table, root_at_load)

    def _build_cases(self, body: BodyModel) -> None:
        """The constant matrices of every load case (the class notes), folded
        (:meth:`_fold_cases`)."""
        m, inertia = segment_inertia(body)
        g = body.gravity_m_s2
        nseg = len(SEGMENTS)
        self._last_rows = None  # (key, A, c) of the last knee_rows call
        self._cases = {}
        self._world = {}
        self._m, self._inertia, self._g = m, inertia, g
        ones = np.zeros((2 * nseg, 2))
        ones[:nseg, 0] = ones[nseg:, 1] = 1.0

        def case(chains, world, tree):
            maps, consts, w_inertia, select, lifts = [], [], [], [], []
            for chain, leg in chains:
                coef = _com_coef(chain)
                ac, bc = coef[..., 0], coef[..., 1]
                to_uv = np.block([[ac.T, bc.T], [-bc.T, ac.T]])  # [U; V] = to_uv @ [Fx; Fy]
                wm = np.concatenate([chain.weight * m, chain.weight * m])
                maps.append(to_uv @ (wm[:, None] * world))
                consts.append(to_uv @ np.concatenate([np.zeros(nseg), chain.weight * m * g]))
                # the root tip's acceleration adds to every COM's: [U; V] += lift @ a0
                lifts.append(to_uv @ (wm[:, None] * ones))
                w_inertia.append(chain.weight * inertia)
                sel = chain.A[:, KNEE_INDEX].copy()
                if leg is not None:
                    sel[:, [KNEES.index(x) for x in KNEES if x != leg]] = 0.0
                select.append(sel)
            return (np.vstack(maps), np.concatenate(consts), np.array(w_inertia),
                    np.vstack(select), tree.A[:, KNEE_INDEX], tree, np.vstack(lifts))

        self._trees = {}
        for stance_right in (True, False):
            rear, front = ("right", "left") if stance_right else ("left", "right")
            tree = build_chain(body, rear)
            front_tree = build_chain(body, front)
            self._trees[stance_right] = (tree, front_tree)
            self._world[stance_right] = _world_map(tree)
            world = self._world[stance_right]
            for double in (False, True, "smooth"):
                if double == "smooth":
                    # smooth load sharing: s * (tree from the rear foot) + (1 - s) * (tree
                    # from the front foot); the shares scale the select rows per tick
                    chains = [(tree, None), (front_tree, None)]
                elif double:
                    chains = [(build_chain(body, rear, hat_share=0.5, legs=(rear,)), rear),
                              (build_chain(body, front, hat_share=0.5, legs=(front,)), front)]
                else:
                    chains = [(tree, None)]
                self._cases[(stance_right, double)] = case(chains, world, tree)
            # the same load case with the kinematics rooted at the front foot (root_at_load)
            self._cases[(stance_right, "front")] = case(
                [(tree, None), (front_tree, None)], _world_map(front_tree), front_tree)
        self._fold_cases()

    def _build_rows(self, body: BodyModel, table, root_at_load: bool) -> None:
        """Each row's state and constants (the class notes), folded per tick
        (:meth:`_fold_rows`)."""
        rows = []
        self._qdd_knee = [tuple(float(x) for x in r) for r in table.qdd[:, KNEE_INDEX]]
        share = getattr(table, "rear_share", None)
        base = getattr(table, "base", None)
        n_rows = table.q.shape[0]
        if base is not None:
            # rollover contact: the root toe's reference motion, added to every segment's
            # angle, rate and acceleration and (its tip's) to every COM's acceleration
            b_angle, b_rate, b_acc = (np.asarray(x, dtype=float) for x in
                                      (base.angle, base.rate, base.acc))
            b_lin = np.asarray(base.acc_xy, dtype=float)
        else:
            b_angle = b_rate = b_acc = np.zeros(n_rows)
            b_lin = np.zeros((n_rows, 2))
        # the root tip's height: the ZMP is where the moment about a point on the floor
        # vanishes (rollover: the root toe tip can be off the floor, e.g. on the heel rocker)
        root = (np.asarray(table.root, dtype=float) if base is not None
                else np.zeros((n_rows, 2)))
        front_rows = np.zeros(n_rows, dtype=bool)
        if root_at_load and base is not None and share is not None:
            # rows rooted at the front foot: the front toe's reference motion from the
            # reference kinematics
            front_rows = np.asarray(table.double_support, dtype=bool) & (
                np.asarray(share, dtype=float) < 0.5)
            ref = forward_kinematics(body, table.q, table.qd, table.qdd, table.stance_right,
                                     root, base=base)
            fside = np.where(np.asarray(table.stance_right, dtype=bool), "left", "right")
            seg = np.array([SEGMENTS.index(f"{x}_toe") for x in fside])
            rows_i = np.arange(n_rows)
            pts = {x: ref.select([f"{x}_tip"])[..., 0] for x in ("right", "left")}  # (3, N, 2)
            tip = np.where((fside == "right")[None, :, None], pts["right"], pts["left"])
            f_angle, f_rate, f_acc = (v[rows_i, seg] for v in (ref.theta, ref.omega, ref.alpha))
            b_angle = np.where(front_rows, f_angle, b_angle)
            b_rate = np.where(front_rows, f_rate, b_rate)
            b_acc = np.where(front_rows, f_acc, b_acc)
            b_lin = np.where(front_rows[:, None], tip[2], b_lin)
            root = np.where(front_rows[:, None], tip[0], root)
        self.front_rooted = front_rows
        self._base_lin = b_lin
        self._root_y = root[:, 1]
        patches = None
        if share is not None and getattr(table, "foot_patches_x_m", None) is not None:
            # the rollover feet's patches (world), relative to the root toe tip
            patches = (np.asarray(table.foot_patches_x_m, dtype=float)
                       - root[:, 0, None, None])
        elif share is not None:
            # the paper's contact patches relative to the rear toe tip (at the origin here)
            rel = forward_kinematics(body, table.q, table.qd, table.qdd, table.stance_right,
                                     np.zeros((table.q.shape[0], 2)))
            patches = default_patches(body, rel, table.stance_right)
        self._couple = {}
        # once: a GaitSamples computes these from its contact labels at each access (read per
        # row, that made this constructor O(n^2): 5.9 s at 2 kHz)
        stance = np.asarray(table.stance_right, dtype=bool)
        doubles = np.asarray(table.double_support, dtype=bool)
        kinds = []
        for k in range(table.q.shape[0]):
            double = bool(doubles[k])
            smooth = double and share is not None
            if smooth:
                right = bool(stance[k])
                sgn_rear = build_chain(body, "right" if right else "left").sign[KNEE_INDEX]
                sgn_front = build_chain(body, "left" if right else "right").sign[KNEE_INDEX]
                rear_col = 0 if right else 1
                # rear knee: -sign C; front knee: +sign C (see dynamics.inverse_dynamics)
                signs = np.where(np.arange(2) == rear_col, -sgn_rear, sgn_front)
                world = self._world[right] if not front_rows[k] else _world_map(
                    self._trees[right][1])
                self._couple[k] = (float(share[k]), patches[k], signs, world)
            kind = "front" if front_rows[k] else ("smooth" if smooth else double)
            kinds.append((bool(stance[k]), kind))
            L, c0, wI, S, D, tree, lift = self._cases[(bool(stance[k]), kind)]
            if base is not None or front_rows[k]:
                c0 = c0 + lift @ b_lin[k]
            if smooth:
                half = S.shape[0] // 2
                S = np.vstack([share[k] * S[:half], (1.0 - share[k]) * S[half:]])
            qk, qdk = table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX]
            # theta = A q + b with the knees split out: theta0 + D q_knee
            theta0 = tree.A @ table.q[k] + tree.b - D @ qk + b_angle[k]
            omega0 = tree.A @ table.qd[k] - D @ qdk + b_rate[k]
            rows.append((theta0, omega0, tree.A @ table.qdd[k] + b_acc[k], L, c0, wI, S, D,
                         len(wI)))
        self._rows = rows
        self._kinds = kinds
        self._fold_rows(share)

    def _knee_torque_unfolded(self, k: int, knee_q_rad, knee_qd_rad_s) -> NDArray[np.float64]:
        """:meth:`knee_torque` by the per-chain equations of the class notes, unfolded: the
        reference the folded path is tested against (not used per tick)."""
        theta0, omega0, alpha, L, c0, wI, S, D, n_chains = self._rows[k]
        theta = theta0 + D @ knee_q_rad
        omega = omega0 + D @ knee_qd_rad_s
        cs, sn = np.cos(theta), np.sin(theta)
        w2 = omega * omega
        uv = (L @ np.concatenate((-sn * alpha - cs * w2, cs * alpha - sn * w2)) + c0)
        uv = uv.reshape(n_chains, 2, -1)
        q_gen = cs * uv[:, 1] - sn * uv[:, 0] + wI * alpha
        tau = q_gen.reshape(-1) @ S
        if k in self._couple:
            pr = np.concatenate((-sn * alpha - cs * w2, cs * alpha - sn * w2))
            tau = tau + self._couple_value(k, cs, sn, alpha, pr[:, None])[:, 0]
        return tau

    def _couple_value(self, k: int, cs, sn, alpha, pr, s2: float = 1.0) -> NDArray:
        """The feet's centre-of-pressure couple on the knees (2, c) for [P; R] columns ``pr``
        (column 0 the state's, the others derivatives: no gravity, no inertia constant);
        ``alpha`` the segments' accelerations and ``s2`` the square of the time scale the
        root tip's reference acceleration takes (:meth:`knee_rows`)."""
        share, patch, signs, world = self._couple[k]
        m, inertia, g = self._m, self._inertia, self._g
        _, _, _, _, _, _, _, D, _ = self._rows[k]
        acc = world @ pr  # (18, c): c''_x, c''_y relative to the rear toe tip
        a0 = self._base_lin[k] * s2 if s2 != 1.0 else self._base_lin[k]
        if a0[0] or a0[1]:
            # the root tip's own acceleration (rollover), in the state's column only
            acc = acc.copy()
            acc[:9, 0] += a0[0]
            acc[9:, 0] += a0[1]
        # COM positions relative to the rear toe tip, from the same coefficients (heights
        # from the floor)
        pos = world @ np.concatenate((cs, sn))
        cx, cy = pos[:9], pos[9:] + self._root_y[k]
        ax, ay = acc[:9], acc[9:]
        n = pr.shape[1]
        grav = np.zeros(n)
        grav[0] = g
        f_y = m @ ay + m.sum() * grav
        alpha_cols = np.zeros((len(alpha), n))
        alpha_cols[:, 0] = alpha
        if n > 1:
            alpha_cols[:, 1:] = D
        k_o = (m * cx) @ (ay + grav) - (m * cy) @ ax + inertia @ alpha_cols
        z = k_o[0] / f_y[0]
        x = centres_of_pressure(np.array([share]), np.array([z]), patch[None])[0]
        lo, hi = patch[:, 0], patch[:, 1]
        w = hi - lo
        base = share * lo[0] + (1 - share) * lo[1]
        width = share * w[0] + (1 - share) * w[1]
        lam = (z - base) / width if width > 0 else 0.0
        if 0.0 < lam < 1.0:
            # x_f - x_r = (lo_f - lo_r) + lambda (w_f - w_r), lambda = (K / F_y - base) / width
            g_cols = f_y * ((lo[1] - lo[0]) - base * (w[1] - w[0]) / width) + (
                k_o * (w[1] - w[0]) / width)
        else:
            g_cols = f_y * (x[1] - x[0])
        return signs[:, None] * share * (1 - share) * g_cols[None, :]

    def _knee_rows_unfolded(self, k: int, knee_q_rad, knee_qd_rad_s, *,
                            couple_slope: bool = True) -> tuple[NDArray, NDArray]:
        """:meth:`knee_rows` by the per-chain equations of the class notes, unfolded: the
        reference the folded path is tested against (not used per tick)."""
        theta0, omega0, alpha, L, c0, wI, S, D, n_chains = self._rows[k]
        theta = theta0 + D @ knee_q_rad
        omega = omega0 + D @ knee_qd_rad_s
        cs, sn = np.cos(theta), np.sin(theta)
        w2 = omega * omega
        # column 0: [P; R] at the row's accelerations; columns 1-2: d[P; R]/d q''_K
        pr = np.empty((2 * cs.size, 3))
        pr[:cs.size, 0] = -sn * alpha - cs * w2
        pr[cs.size:, 0] = cs * alpha - sn * w2
        pr[:cs.size, 1:] = -sn[:, None] * D
        pr[cs.size:, 1:] = cs[:, None] * D
        uv = L @ pr
        uv[:, 0] += c0
        uv = uv.reshape(n_chains, 2, -1, 3)
        q_gen = cs[:, None] * uv[:, 1] - sn[:, None] * uv[:, 0]
        q_gen[..., 0] += wI * alpha
        q_gen[..., 1:] += wI[..., None] * D
        out = S.T @ q_gen.reshape(-1, 3)
        if k in self._couple:
            if couple_slope:
                out = out + self._couple_value(k, cs, sn, alpha, pr)
            else:  # the couple at the row's accelerations, in c only (see knee_rows)
                out[:, :1] = out[:, :1] + self._couple_value(k, cs, sn, alpha, pr[:, :1])
        A = out[:, 1:]
        qdd0, qdd1 = self._qdd_knee[k]
        return A, out[:, 0] - A[:, 0] * qdd0 - A[:, 1] * qdd1

    def knee_rows(self, k: int, knee_q_rad, knee_qd_rad_s, *, couple_slope: bool = True,
                  time_scale: float = 1.0) -> tuple[NDArray, NDArray]:
        """Knee rows ``tau_K = A q''_K + c`` at tick ``k`` and the measured knees.

        ``A`` (2, 2) is the derivative of :meth:`knee_torque` by the knee accelerations (in
        single support the knee block ``M_KK`` of :func:`.dynamics.equations_of_motion`),
        ``c`` (2,) the rest (``h_K + M_KO q''_O`` there): the torques are affine in the knee
        accelerations, the other joints' accelerations being the row's.

        ``time_scale`` ``gamma`` (the cadence over the table's, e.g. a phase estimate's
        ``phase_rate * cycle_time``): the other joints (and, with rollover contact, the root
        toe) walk the row's gait played ``gamma`` times as fast, ``q(t) = q_0(gamma t)``, so
        at the row's phase their rates are ``gamma q_0'`` and their accelerations
        ``gamma^2 q_0''`` (a constant cadence: no phase-acceleration term). In the folded
        terms: the reference part of the segment rates by ``gamma``, of the segment and root
        tip accelerations (and the inertia term on them) by ``gamma^2``; gravity and the
        measured knees as they are. ``c`` then holds the velocity products at those rates
        (``gamma^2`` of the reference's own when the knees are on it) and ``M_KO`` times the
        accelerations; ``A`` does not depend on ``gamma`` but through the feet's couple (its
        centre of pressure moves with the accelerations). 1 is the table itself, bit for bit.

        ``couple_slope=False`` leaves the feet's centre-of-pressure couple (smooth load
        sharing in double support) out of ``A``: it is taken at the row's accelerations, in
        ``c``. The couple's dependence on the accelerations (through the ZMP) is the load
        distribution's, not inertia, and mid-way through double support it can make a knee's
        ``A`` negative; the simulated plant integrates with the inertia alone.

        Folded (:meth:`_fold_rows`): the same equations as :meth:`_knee_rows_unfolded`.

        The last call's rows are kept: a call at the same tick and the same knees (bit for
        bit) returns them again, read-only. In the control loop the driver's motion check
        asks for the rows at the encoders' reading and the plant at its state, the same
        numbers without sensor faults: one evaluation a tick instead of two.
        """
        q = knee_q_rad.tolist() if type(knee_q_rad) is np.ndarray else list(knee_q_rad)
        qd = knee_qd_rad_s.tolist() if type(knee_qd_rad_s) is np.ndarray \
            else list(knee_qd_rad_s)
        gamma = float(time_scale)
        key = (k, couple_slope, gamma, *q, *qd)
        last = self._last_rows
        if last is not None and last[0] == key:
            return last[1], last[2]
        A, c = self._knee_rows(k, q + qd, couple_slope, gamma)
        A.flags.writeable = c.flags.writeable = False
        self._last_rows = (key, A, c)
        return A, c

    def _knee_rows(self, k: int, x, couple_slope: bool, gamma: float = 1.0
                   ) -> tuple[NDArray, NDArray]:
        """:meth:`knee_rows` of ``x`` (4,): the knee angles then the knee rates, at time scale
        ``gamma``."""
        base, big, alpha2, d2, T, weights, e0, e12, alpha2_ref, e0_ref, gvec = self._fast[k]
        n2 = 2 * len(SEGMENTS)
        s2 = 1.0
        if gamma != 1.0:  # the reference's rates by gamma, its accelerations by gamma^2
            base, alpha2, e0, alpha2_ref, e0_ref, gvec, s2 = self._scaled(k, gamma)
        ang = base + big @ np.array(x, dtype=float)
        s = np.sin(ang[:2 * n2])  # [cos; sin] then [-sin; cos] (see _fold_rows)
        f, fp = s[:n2], s[n2:]
        w2 = ang[2 * n2:]
        w2 = w2 * w2
        # d[P; R]/d q''_K (columns 1-2)
        pr12 = fp[:, None] * d2
        G = f @ T
        if weights is not None:
            G = weights @ G.reshape(2, -1)
        G = G.reshape(2, -1)
        Gm = G[:, :n2]
        g0 = G[:, n2:] @ gvec  # gravity and (rollover) the root tip's acceleration
        A = Gm @ pr12 + e12
        if k not in self._couple:
            # c at zero knee accelerations directly (see _fold_rows)
            return A, Gm @ (fp * alpha2 - f * w2) + g0 + e0
        # the feet's couple needs [P; R] at the row's accelerations
        pr0 = fp * alpha2_ref - f * w2
        tau0 = Gm @ pr0 + g0 + e0_ref
        alpha = self._rows[k][2] * s2 if s2 != 1.0 else self._rows[k][2]
        cs, sn = f[:n2 // 2], f[n2 // 2:]
        if couple_slope:
            cv = self._couple_value(k, cs, sn, alpha, np.column_stack((pr0, pr12)), s2)
            tau0 = tau0 + cv[:, 0]
            A = A + cv[:, 1:]
        else:  # the couple at the row's accelerations, in c only (see above)
            tau0 = tau0 + self._couple_value(k, cs, sn, alpha, pr0[:, None], s2)[:, 0]
        qdd0, qdd1 = self._qdd_knee[k]
        return A, tau0 - s2 * (A[:, 0] * qdd0 + A[:, 1] * qdd1)

    def _scaled(self, k: int, gamma: float) -> tuple:
        """Tick ``k``'s folded reference terms at time scale ``gamma`` (:meth:`knee_rows`):
        the segment rates' reference part (the last third of ``base``) by ``gamma``; the
        accelerations' (``alpha2``, ``alpha2_ref``), the inertia term on them (``e0``,
        ``e0_ref``) and the root tip's (the lift columns of ``gvec``) by ``gamma^2``."""
        base, _, alpha2, _, _, _, e0, _, alpha2_ref, e0_ref, gvec = self._fast[k]
        s2 = gamma * gamma
        n4 = 4 * len(SEGMENTS)
        base = np.concatenate((base[:n4], gamma * base[n4:]))
        gvec = np.concatenate((gvec[:1], s2 * gvec[1:]))
        return base, s2 * alpha2, s2 * e0, s2 * alpha2_ref, s2 * e0_ref, gvec, s2

    def knee_torque(self, k: int, knee_q_rad, knee_qd_rad_s, *, time_scale: float = 1.0
                    ) -> NDArray[np.float64]:
        """Required knee torques (2,) [right, left] at tick ``k`` and the measured knees, the
        knee accelerations the row's (``time_scale``: as :meth:`knee_rows`, the knees' own
        reference acceleration by its square too).

        Folded (:meth:`_fold_rows`): the same equations as :meth:`_knee_torque_unfolded`.
        """
        base, big, _, _, T, weights, _, _, alpha2_ref, e0_ref, gvec = self._fast[k]
        gamma, s2 = float(time_scale), 1.0
        if gamma != 1.0:
            base, _, _, alpha2_ref, e0_ref, gvec, s2 = self._scaled(k, gamma)
        n2 = 2 * len(SEGMENTS)
        ang = base + big @ np.concatenate((knee_q_rad, knee_qd_rad_s))
        s = np.sin(ang[:2 * n2])
        f, fp = s[:n2], s[n2:]
        w2 = ang[2 * n2:]
        pr0 = fp * alpha2_ref - f * (w2 * w2)
        G = f @ T
        if weights is not None:
            G = weights @ G.reshape(2, -1)
        G = G.reshape(2, -1)
        tau = G[:, :n2] @ pr0 + G[:, n2:] @ gvec + e0_ref
        if k in self._couple:
            tau = tau + self._couple_value(k, f[:n2 // 2], f[n2 // 2:], self._rows[k][2] * s2,
                                           pr0[:, None], s2)[:, 0]
        return tau

    def _fold_rows(self, share) -> None:
        """The constants of :meth:`knee_rows` and :meth:`knee_torque` folded per load case and
        per tick.

        With ``f = [cos theta; sin theta]`` (18,) and ``[P; R]`` (18, 3) as in the class notes
        (column 0 the state's, columns 1-2 the derivatives by the knee accelerations),
        ``tau = G(f) [P; R] + g(f) + E``: ``[G g] = f @ T`` is linear in ``f`` (``T``, per
        load case, sums each chain's ``select^T diag(cos) L_V - select^T diag(sin) L_U`` and
        the constants the same way), ``E`` is the inertia term
        ``select^T diag(w I) [theta'' | D]`` of the tick. The constants are three columns:
        gravity and, with rollover contact, the root tip's acceleration ``(x'', y'')`` (the
        lift), weighted per tick by ``[1, x'', y'']``. Smooth load sharing (and the
        front-rooted rows of ``root_at_load``) scales the two chains' select rows by the
        tick's shares, so ``T`` is their share-weighted sum. ``c`` is the torque at zero knee
        accelerations: the same form with the row's ``theta''`` less the knees' part. The
        feet's centre-of-pressure couple stays :meth:`_couple_value`, on the folded
        ``[P; R]``. One tick is then about fifteen fixed-size numpy operations instead of
        thirty.
        """
        nseg = len(SEGMENTS)
        folded = self._folded
        # per tick, vectorised over the ticks of each load case (a loop of small numpy calls
        # per tick took seconds at 2 kHz)
        n = len(self._rows)
        theta0 = np.array([r[0] for r in self._rows]).reshape(n, nseg)
        omega0 = np.array([r[1] for r in self._rows]).reshape(n, nseg)
        alpha = np.array([r[2] for r in self._rows]).reshape(n, nseg)
        qdd = np.array(self._qdd_knee).reshape(n, 2)
        base = np.hstack([np.tile(theta0, 4) + _ANGLE_OFFSET, omega0, omega0])
        alpha2 = np.hstack([alpha, alpha])
        keys = self._kinds
        gvec = np.column_stack((np.ones(n), self._base_lin))
        e0, e12 = np.empty((n, 2)), np.empty((n, 2, 2))
        alpha2c = np.empty_like(alpha2)
        for key in set(keys):
            idx = np.array([k for k in range(n) if keys[k] == key])
            _, d2, _, M, D = folded[key]
            w = (np.column_stack([share[idx], 1.0 - share[idx]]) if _shared(key[1])
                 else np.ones((idx.size, 1)))
            # E = sum_c w_c M_c [alpha | D]: column 0 per tick, columns 1-2 per tick's shares
            e0[idx] = sum(w[:, c:c + 1] * (alpha[idx] @ Mc.T) for c, Mc in enumerate(M))
            e12[idx] = sum(w[:, c, None, None] * (Mc @ D) for c, Mc in enumerate(M))
            # c = tau at zero knee accelerations: the row's alpha less the knees' part (and
            # the inertia term's), so no A q''_K,ref is taken off per tick
            alpha2c[idx] = alpha2[idx] - qdd[idx] @ d2.T
        e0c = e0 - np.einsum("nij,nj->ni", e12, qdd)
        fast = []
        for k in range(n):
            big, d2, T, _, _ = folded[keys[k]]
            weights = (np.array([share[k], 1.0 - share[k]]) if _shared(keys[k][1]) else None)
            fast.append((base[k], big, alpha2c[k], d2, T, weights, e0c[k], e12[k], alpha2[k],
                         e0[k], gvec[k]))
        self._fast = fast

    def _fold_cases(self) -> None:
        """Per load case, the matrices of :meth:`_fold_rows` that do not depend on the tick
        (``self._folded``)."""
        nseg = len(SEGMENTS)

        def fold(L, consts, S, nc):
            # consts (2 nc nseg, r): the constant columns of [U; V]
            r = consts.shape[1]
            T = np.zeros((2 * nseg, 2, 2 * nseg + r))
            for c in range(nc):
                u = slice(2 * c * nseg, (2 * c + 1) * nseg)
                v = slice((2 * c + 1) * nseg, (2 * c + 2) * nseg)
                sc = S[c * nseg:(c + 1) * nseg]  # (9, 2)
                T[:nseg, :, :2 * nseg] += sc[:, :, None] * L[v][:, None, :]
                T[:nseg, :, 2 * nseg:] += sc[:, :, None] * consts[v][:, None, :]
                T[nseg:, :, :2 * nseg] -= sc[:, :, None] * L[u][:, None, :]
                T[nseg:, :, 2 * nseg:] -= sc[:, :, None] * consts[u][:, None, :]
            return T.reshape(2 * nseg, -1)

        folded = {}
        for key, (L, c0, wI, S, D, tree, lift) in self._cases.items():
            nc = len(wI)
            consts = np.column_stack((c0, lift))
            # theta + pi/2 (cos), theta (sin), theta + pi (-sin), theta + pi/2 (cos), omega x 2
            big = np.zeros((6 * nseg, 4))
            big[:4 * nseg, :2] = np.vstack([D] * 4)
            big[4 * nseg:, 2:] = np.vstack([D] * 2)
            if _shared(key[1]):
                # per chain, unscaled: the tick's shares weight the two folds
                T = np.hstack([fold(L[c * 2 * nseg:(c + 1) * 2 * nseg],
                                    consts[c * 2 * nseg:(c + 1) * 2 * nseg],
                                    S[c * nseg:(c + 1) * nseg], 1) for c in range(nc)])
            else:
                T = fold(L, consts, S, nc)
            # the inertia term's map select^T diag(w I), per chain (shared: the shares weight)
            M = [S[c * nseg:(c + 1) * nseg].T * wI[c] for c in range(nc)]
            folded[key] = (big, np.vstack([D, D]), T, M if _shared(key[1]) else [sum(M)], D)
        self._folded = folded


def _shared(kind) -> bool:
    """The two trees' select rows weighted per tick by the shares (smooth sharing, and the
    front-rooted rows of ``root_at_load``)."""
    return kind in ("smooth", "front")


#: added to the four tiled copies of the segment angles: their sines are then
#: ``[cos; sin; -sin; cos]`` (see :meth:`MeasuredKneeDynamics.knee_rows`)
_ANGLE_OFFSET = np.concatenate([np.full(len(SEGMENTS), np.pi / 2), np.zeros(len(SEGMENTS)),
                                np.full(len(SEGMENTS), np.pi), np.full(len(SEGMENTS), np.pi / 2)])


def _world_map(tree) -> NDArray:
    """``[c''_x; c''_y] = W [P; R]`` (and the COM positions from the root tip with
    ``[cos; sin]``) of a tree's segments, (18, 18)."""
    com_w = _com_coef(tree)
    aw, bw = com_w[..., 0], com_w[..., 1]
    return np.block([[aw, -bw], [bw, aw]])


def _com_coef(chain) -> NDArray:
    zero = np.zeros((len(SEGMENTS), 2))
    return np.stack([chain.coef.get(f"{s}_com", zero) for s in SEGMENTS])
