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
from .closure import close_double_support
from .dynamics import centres_of_pressure, default_patches, inverse_dynamics, segment_inertia
from .gait import GaitSamples, GaitSpec, evaluate_gait
from .kinematics import build_chain, forward_kinematics
from .reference import KNEE_INDEX, KNEES, ReferenceTable

__all__ = ["core_knee_torque", "MeasuredKneeDynamics"]


def core_knee_torque(body: BodyModel, gait: GaitSpec, t_s: float,
                     knee_q_rad: NDArray | None = None, knee_qd_rad_s: NDArray | None = None
                     ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Core inverse dynamics on one sample: (q, qd, qdd) (8,) and the knee torques (2,).

    The reference gait at ``t_s``, with the knees' angle and rate replaced by the measured ones
    when given (the knee acceleration stays the reference one). With smooth load sharing the
    feet's centres of pressure stay on their reference footprints.
    """
    g = close_double_support(body, evaluate_gait(gait, t_s))
    q, qd = g.q.copy(), g.qd.copy()
    if knee_q_rad is not None:
        q[0, KNEE_INDEX] = knee_q_rad
    if knee_qd_rad_s is not None:
        qd[0, KNEE_INDEX] = knee_qd_rad_s
    kin = forward_kinematics(body, q, qd, g.qdd, g.stance_right, g.root)
    patches = None
    if g.rear_share is not None:
        # the feet stay on their reference footprints whatever the measured knees do
        ref = forward_kinematics(body, g.q, g.qd, g.qdd, g.stance_right, g.root)
        patches = default_patches(body, ref, g.stance_right)
    dyn = inverse_dynamics(body, kin, g.stance_right, g.double_support, g.front_root,
                           rear_share=g.rear_share, foot_patches_x_m=patches)
    return q[0], qd[0], g.qdd[0], dyn.torque_nm[0, KNEE_INDEX]


class MeasuredKneeDynamics:
    """Knee torques of the core at a measured knee state, one tick at a time.

    The state is the reference row of tick ``k`` with both knees' angle and rate replaced by the
    measured ones (the knee accelerations stay the reference ones), as in
    :func:`core_knee_torque`. Per load case (right/left stance, single/double support) every
    constant of the core's equations is folded into one matrix at start-up, so a tick is a dozen
    fixed-size numpy operations (~15 us) instead of the core's ~2 ms on one sample.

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
    """

    def __init__(self, body: BodyModel, table: ReferenceTable | GaitSamples) -> None:
        # any rows with q, qd, qdd (n, 8), stance_right and double_support (n,): the
        # controller's closed-loop table, or the plant's gait samples on the same grid
        if table.stance_right is None or table.double_support is None:
            raise ValueError("table needs stance_right and double_support")
        m, inertia = segment_inertia(body)
        g = body.gravity_m_s2
        nseg = len(SEGMENTS)
        self._cases = {}
        self._world = {}
        self._m, self._inertia, self._g = m, inertia, g
        for stance_right in (True, False):
            rear, front = ("right", "left") if stance_right else ("left", "right")
            tree = build_chain(body, rear)
            com_w = _com_coef(tree)  # (i, s, 2)
            aw, bw = com_w[..., 0], com_w[..., 1]
            world = np.block([[aw, -bw], [bw, aw]])  # [c''_x; c''_y] = world @ [P; R]
            self._world[stance_right] = world
            for double in (False, True, "smooth"):
                if double == "smooth":
                    # smooth load sharing: s * (tree from the rear foot) + (1 - s) * (tree
                    # from the front foot); the shares scale the select rows per tick
                    chains = [(tree, None), (build_chain(body, front), None)]
                elif double:
                    chains = [(build_chain(body, rear, hat_share=0.5, legs=(rear,)), rear),
                              (build_chain(body, front, hat_share=0.5, legs=(front,)), front)]
                else:
                    chains = [(tree, None)]
                maps, consts, w_inertia, select = [], [], [], []
                for chain, leg in chains:
                    coef = _com_coef(chain)
                    ac, bc = coef[..., 0], coef[..., 1]
                    to_uv = np.block([[ac.T, bc.T], [-bc.T, ac.T]])  # [U; V] = to_uv @ [Fx; Fy]
                    wm = np.concatenate([chain.weight * m, chain.weight * m])
                    maps.append(to_uv @ (wm[:, None] * world))
                    consts.append(to_uv @ np.concatenate([np.zeros(nseg), chain.weight * m * g]))
                    w_inertia.append(chain.weight * inertia)
                    sel = chain.A[:, KNEE_INDEX].copy()
                    if leg is not None:
                        sel[:, [KNEES.index(x) for x in KNEES if x != leg]] = 0.0
                    select.append(sel)
                knee_cols = tree.A[:, KNEE_INDEX]
                self._cases[(stance_right, double)] = (
                    np.vstack(maps), np.concatenate(consts), np.array(w_inertia),
                    np.vstack(select), knee_cols, tree)
        rows = []
        self._qdd_knee = [tuple(float(x) for x in r) for r in table.qdd[:, KNEE_INDEX]]
        share = getattr(table, "rear_share", None)
        if getattr(table, "base", None) is not None:
            raise ValueError("measured knee dynamics need the paper's contact model (the stance "
                             "toe flat and still)")
        patches = None
        if share is not None:
            # the paper's contact patches relative to the rear toe tip (at the origin here)
            rel = forward_kinematics(body, table.q, table.qd, table.qdd, table.stance_right,
                                     np.zeros((table.q.shape[0], 2)))
            patches = default_patches(body, rel, table.stance_right)
        self._couple = {}
        # once: a GaitSamples computes these properties from its contact labels at each access
        stance, doubles = np.asarray(table.stance_right), np.asarray(table.double_support)
        self._stance, self._doubles = stance, doubles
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
                self._couple[k] = (float(share[k]), patches[k], signs, right)
            L, c0, wI, S, D, tree = self._cases[(bool(stance[k]),
                                                 "smooth" if smooth else double)]
            if smooth:
                half = S.shape[0] // 2
                S = np.vstack([share[k] * S[:half], (1.0 - share[k]) * S[half:]])
            qk, qdk = table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX]
            # theta = A q + b with the knees split out: theta0 + D q_knee
            theta0 = tree.A @ table.q[k] + tree.b - D @ qk
            omega0 = tree.A @ table.qd[k] - D @ qdk
            rows.append((theta0, omega0, tree.A @ table.qdd[k], L, c0, wI, S, D, len(wI)))
        self._rows = rows
        self._fold_rows(table)

    def _fold_rows(self, table) -> None:
        """The constants of :meth:`knee_rows` folded per load case and per tick.

        With ``f = [cos theta; sin theta]`` (18,) and ``[P; R]`` (18, 3) as in the class notes
        (column 0 the state's, columns 1-2 the derivatives by the knee accelerations),
        ``tau = G(f) [P; R] + g(f) + E``: ``[G g] = f @ T`` is linear in ``f`` (``T``, per
        load case, sums each chain's ``select^T diag(cos) L_V - select^T diag(sin) L_U`` and
        the gravity constants the same way), ``E`` is the inertia term
        ``select^T diag(w I) [theta'' | D]`` of the tick. Smooth load sharing scales the two
        chains' select rows by the tick's shares, so ``T`` is their share-weighted sum.
        ``c`` is the torque at zero knee accelerations: the same form with the row's
        ``theta''`` less the knees' part. One tick is then about fifteen fixed-size numpy
        operations instead of thirty (half the time).
        """
        nseg = len(SEGMENTS)
        half = np.pi / 2

        def fold(L, c0, S, nc):
            T = np.zeros((2 * nseg, 2, 2 * nseg + 1))
            for c in range(nc):
                u, v = slice(2 * c * nseg, (2 * c + 1) * nseg), \
                    slice((2 * c + 1) * nseg, (2 * c + 2) * nseg)
                lu, lv, cu, cv = L[u], L[v], c0[u], c0[v]
                sc = S[c * nseg:(c + 1) * nseg]  # (9, 2)
                T[:nseg, :, :2 * nseg] += sc[:, :, None] * lv[:, None, :]
                T[:nseg, :, 2 * nseg] += sc * cv[:, None]
                T[nseg:, :, :2 * nseg] -= sc[:, :, None] * lu[:, None, :]
                T[nseg:, :, 2 * nseg] -= sc * cu[:, None]
            return T.reshape(2 * nseg, -1)

        folded = {}
        for key, (L, c0, wI, S, D, tree) in self._cases.items():
            nc = len(wI)
            # theta + pi/2 (cos), theta (sin), theta + pi (-sin), theta + pi/2 (cos), omega x 2
            big = np.zeros((6 * nseg, 4))
            big[:4 * nseg, :2] = np.vstack([D] * 4)
            big[4 * nseg:, 2:] = np.vstack([D] * 2)
            if key[1] == "smooth":
                # per chain, unscaled: the tick's shares weight the two folds
                T = np.hstack([fold(L[c * 2 * nseg:(c + 1) * 2 * nseg],
                                    c0[c * 2 * nseg:(c + 1) * 2 * nseg],
                                    S[c * nseg:(c + 1) * nseg], 1) for c in range(nc)])
            else:
                T = fold(L, c0, S, nc)
            # the inertia term's map select^T diag(w I), per chain (smooth: the shares weight)
            M = [S[c * nseg:(c + 1) * nseg].T * wI[c] for c in range(nc)]
            folded[key] = (big, np.vstack([D, D]), T, M if key[1] == "smooth" else [sum(M)], D)
        share = getattr(table, "rear_share", None)
        offset = np.concatenate([np.full(nseg, half), np.zeros(nseg), np.full(nseg, np.pi),
                                 np.full(nseg, half)])
        # per tick, vectorised over the ticks of each load case (a loop of small numpy calls
        # per tick took seconds at 2 kHz)
        n = len(self._rows)
        theta0 = np.array([r[0] for r in self._rows])
        omega0 = np.array([r[1] for r in self._rows])
        alpha = np.array([r[2] for r in self._rows])
        qdd = np.array(self._qdd_knee).reshape(n, 2)
        base = np.hstack([np.tile(theta0, 4) + offset, omega0, omega0])
        alpha2 = np.hstack([alpha, alpha])
        keys = [(bool(self._stance[k]), "smooth" if k in self._couple
                 else bool(self._doubles[k])) for k in range(n)]
        e0, e12 = np.empty((n, 2)), np.empty((n, 2, 2))
        alpha2c = np.empty_like(alpha2)
        for key in set(keys):
            idx = np.array([k for k in range(n) if keys[k] == key])
            _, d2, _, M, D = folded[key]
            w = np.column_stack([share[idx], 1.0 - share[idx]]) if key[1] == "smooth" \
                else np.ones((idx.size, 1))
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
            weights = np.array([share[k], 1.0 - share[k]]) if keys[k][1] == "smooth" else None
            fast.append((base[k], big, alpha2c[k], d2, T, weights, e0c[k], e12[k], alpha2[k],
                         e0[k]))
        self._fast = fast

    def knee_torque(self, k: int, knee_q_rad, knee_qd_rad_s) -> NDArray[np.float64]:
        """Required knee torques (2,) [right, left] at tick ``k`` and the measured knees."""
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

    def _couple_value(self, k: int, cs, sn, alpha, pr) -> NDArray:
        """The feet's centre-of-pressure couple on the knees (2, c) for [P; R] columns ``pr``
        (column 0 the state's, the others derivatives: no gravity, no inertia constant)."""
        share, patch, signs, right = self._couple[k]
        world = self._world[right]
        m, inertia, g = self._m, self._inertia, self._g
        _, _, _, _, _, _, _, D, _ = self._rows[k]
        acc = world @ pr  # (18, c): c''_x, c''_y relative to the rear toe tip
        # COM positions relative to the rear toe tip, from the same coefficients
        pos = world @ np.concatenate((cs, sn))
        cx, cy = pos[:9], pos[9:]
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


    def knee_rows(self, k: int, knee_q_rad, knee_qd_rad_s) -> tuple[NDArray, NDArray]:
        """Knee rows ``tau_K = A q''_K + c`` at tick ``k`` and the measured knees.

        ``A`` (2, 2) is the derivative of :meth:`knee_torque` by the knee accelerations (in
        single support the knee block ``M_KK`` of :func:`.dynamics.equations_of_motion`),
        ``c`` (2,) the rest (``h_K + M_KO q''_O`` there): the torques are affine in the knee
        accelerations, the other joints' accelerations being the row's.
        """
        base, big, alpha2, d2, T, weights, e0, e12, alpha2_ref, e0_ref = self._fast[k]
        n2 = 2 * len(SEGMENTS)
        ang = base + big @ np.concatenate((knee_q_rad, knee_qd_rad_s))
        s = np.sin(ang[:2 * n2])  # [cos; sin] then [-sin; cos] (see _fold_rows)
        f, fp = s[:n2], s[n2:]
        w2 = ang[2 * n2:]
        w2 = w2 * w2
        # [P; R] d/d q''_K (columns 1-2) and, for c, at zero knee accelerations
        pr12 = fp[:, None] * d2
        G = f @ T
        if weights is not None:
            G = weights @ G.reshape(2, -1)
        G = G.reshape(2, -1)
        Gm = G[:, :n2]
        A = Gm @ pr12 + e12
        if k not in self._couple:
            return A, Gm @ (fp * alpha2 - f * w2) + G[:, n2] + e0
        # the feet's couple needs [P; R] at the row's accelerations
        pr0 = fp * alpha2_ref - f * w2
        out = np.column_stack((Gm @ pr0 + G[:, n2] + e0_ref, A)) + self._couple_value(
            k, f[:n2 // 2], f[n2 // 2:], self._rows[k][2], np.column_stack((pr0, pr12)))
        A = out[:, 1:]
        qdd0, qdd1 = self._qdd_knee[k]
        return A, out[:, 0] - A[:, 0] * qdd0 - A[:, 1] * qdd1


def _com_coef(chain) -> NDArray:
    zero = np.zeros((len(SEGMENTS), 2))
    return np.stack([chain.coef.get(f"{s}_com", zero) for s in SEGMENTS])
