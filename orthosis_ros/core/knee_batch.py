"""The driver's knee rows (:class:`orthosis_ros.core.knee_dynamics.MeasuredKneeDynamics`) for
many knee states of one tick at once: the same folded equations vectorised over the states,
for tables taken at start-up (the phase sensitivity over an estimator's phase uncertainty,
:func:`orthosis_ros.control.drive.knee_model`), never per tick (a single state is faster
through :meth:`~orthosis_ros.core.knee_dynamics.MeasuredKneeDynamics.knee_rows`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .body import SEGMENTS
from .dynamics import centres_of_pressure

__all__ = ["BatchedKneeRows"]


class BatchedKneeRows:
    """:meth:`knee_rows_many`, a mixin over
    :class:`~orthosis_ros.core.knee_dynamics.MeasuredKneeDynamics`'s folded terms (``_fast``,
    ``_scaled``, ``_couple``, ``_rows``: its notes and :meth:`_fold_rows`)."""

    def knee_rows_many(self, k: int, knee_q_rad, knee_qd_rad_s, *, time_scale: float = 1.0
                       ) -> tuple[NDArray, NDArray]:
        """:meth:`knee_rows` at tick ``k`` for many knee states at once (vectorised; for
        tables taken at start-up, not per tick): ``knee_q_rad``, ``knee_qd_rad_s`` (m, 2) rad,
        rad/s; returns ``A`` (m, 2, 2) and ``c`` (m, 2), each state's as :meth:`knee_rows`
        gives it (with the couple's slope in ``A``), to rounding."""
        base, big, alpha2, d2, T, weights, e0, e12, alpha2_ref, e0_ref, gvec = self._fast[k]
        n2 = 2 * len(SEGMENTS)
        gamma, s2 = float(time_scale), 1.0
        if gamma != 1.0:
            base, alpha2, e0, alpha2_ref, e0_ref, gvec, s2 = self._scaled(k, gamma)
        x = np.hstack((np.asarray(knee_q_rad, dtype=float).reshape(-1, 2),
                       np.asarray(knee_qd_rad_s, dtype=float).reshape(-1, 2)))
        m = x.shape[0]
        ang = base + x @ big.T  # (m, 6 nseg)
        s = np.sin(ang[:, :2 * n2])
        f, fp = s[:, :n2], s[:, n2:]
        w2 = ang[:, 2 * n2:]
        w2 = w2 * w2
        pr12 = fp[:, :, None] * d2  # (m, n2, 2)
        G = f @ T
        if weights is not None:
            G = np.einsum("c,mcz->mz", weights, G.reshape(m, 2, -1))
        G = G.reshape(m, 2, -1)
        Gm = G[:, :, :n2]
        g0 = G[:, :, n2:] @ gvec
        A = Gm @ pr12 + e12
        if k not in self._couple:
            return A, np.einsum("mij,mj->mi", Gm, fp * alpha2 - f * w2) + g0 + e0
        pr0 = fp * alpha2_ref - f * w2
        tau0 = np.einsum("mij,mj->mi", Gm, pr0) + g0 + e0_ref
        alpha = self._rows[k][2] * s2 if s2 != 1.0 else self._rows[k][2]
        cv = self._couple_many(k, f[:, :n2 // 2], f[:, n2 // 2:], alpha,
                               np.concatenate((pr0[:, :, None], pr12), axis=2), s2)
        tau0 = tau0 + cv[:, :, 0]
        A = A + cv[:, :, 1:]
        qdd0, qdd1 = self._qdd_knee[k]
        return A, tau0 - s2 * (A[:, :, 0] * qdd0 + A[:, :, 1] * qdd1)

    def _couple_many(self, k: int, cs, sn, alpha, pr, s2: float = 1.0) -> NDArray:
        """:meth:`_couple_value` for many states: ``cs``, ``sn`` (m, nseg), ``pr`` (m, 18, c);
        returns (m, 2, c)."""
        share, patch, signs, world = self._couple[k]
        m_seg, inertia, g = self._m, self._inertia, self._g
        D = self._rows[k][7]
        nseg = len(SEGMENTS)
        acc = np.einsum("ij,mjc->mic", world, pr)  # (m, 18, c)
        a0 = self._base_lin[k] * s2 if s2 != 1.0 else self._base_lin[k]
        acc[:, :nseg, 0] += a0[0]
        acc[:, nseg:, 0] += a0[1]
        pos = np.hstack((cs, sn)) @ world.T
        cx, cy = pos[:, :nseg], pos[:, nseg:] + self._root_y[k]
        ax, ay = acc[:, :nseg], acc[:, nseg:]
        n = pr.shape[2]
        grav = np.zeros(n)
        grav[0] = g
        f_y = np.einsum("j,mjc->mc", m_seg, ay) + m_seg.sum() * grav
        alpha_cols = np.zeros((len(alpha), n))
        alpha_cols[:, 0] = alpha
        if n > 1:
            alpha_cols[:, 1:] = D
        k_o = (np.einsum("mj,mjc->mc", m_seg * cx, ay + grav)
               - np.einsum("mj,mjc->mc", m_seg * cy, ax) + inertia @ alpha_cols)
        z = k_o[:, 0] / f_y[:, 0]
        mm = z.size
        x = centres_of_pressure(np.full(mm, share), z, np.broadcast_to(patch, (mm, 2, 2)))
        lo, hi = patch[:, 0], patch[:, 1]
        w = hi - lo
        base = share * lo[0] + (1 - share) * lo[1]
        width = share * w[0] + (1 - share) * w[1]
        out = f_y * (x[:, 1] - x[:, 0])[:, None]
        if width > 0:
            lam = (z - base) / width
            inside = (lam > 0.0) & (lam < 1.0)
            slope = f_y * ((lo[1] - lo[0]) - base * (w[1] - w[0]) / width) + (
                k_o * (w[1] - w[0]) / width)
            out = np.where(inside[:, None], slope, out)
        return signs[None, :, None] * share * (1 - share) * out[:, None, :]
