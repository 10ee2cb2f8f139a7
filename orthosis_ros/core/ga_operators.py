"""The real-coded GA's operators (paper §IV, §V-C): binary tournament selection, simulated
binary crossover (SBX, [1]) and polynomial mutation (PM, [2]), each a pure function of whole
arrays, its randomness an argument (``rng: np.random.Generator``) so a seed fixes a run. The
bounded SBX and PM follow Deb's reference C code as pymoo does
(``pymoo/operators/crossover/sbx.py``, ``pymoo/operators/mutation/pm.py``).

:mod:`orthosis_ros.core.ga`'s loop uses them (through :func:`sbx_apply` and :func:`pm_apply`,
the same arithmetic with the uniform draws handed in, for K runs at once); their names stay
importable from there.

References
----------
.. [1] K. Deb and R. B. Agrawal, "Simulated binary crossover for continuous search space",
   Complex Systems 9 (1995) 115-148.
.. [2] K. Deb and M. Goyal, "A combined genetic adaptive search (GeneAS) for engineering
   design", Computer Science and Informatics 26 (1996) 30-45.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["binary_tournament", "sbx_spread_factor_cdf", "sbx_crossover", "sbx_apply",
           "polynomial_mutation", "pm_apply"]

FloatArray = npt.NDArray[np.float64]

_EPS = 1e-14


def binary_tournament(fitness: FloatArray, n_select: int, rng: np.random.Generator) -> np.ndarray:
    """Binary tournament selection on a scalar fitness (minimised), pymoo's pairing.

    Parameters
    ----------
    fitness : ndarray, shape (N,)
        Lower is better; NaN loses to any number.
    n_select : int
        Number of winners.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of int, shape (n_select,)
        Indices of the winners (the better of the two; ties go to the first drawn).

    Notes
    -----
    The ``2 n_select`` competitors are consecutive pairs of concatenated random permutations
    of ``0..N-1``, as pymoo's ``TournamentSelection`` draws them: each individual enters
    about ``2 n_select / N`` tournaments (exactly 2 per generation in the GA), so the
    selection pressure comes from the comparison alone and no individual is left out or
    drawn many times by chance.
    """
    fitness = np.asarray(fitness, dtype=float)
    if fitness.ndim != 1 or fitness.size < 1:
        raise ValueError(f"fitness must have shape (N,), got {fitness.shape}")
    n = fitness.size
    need = 2 * int(n_select)
    perms = [rng.permutation(n) for _ in range(-(-need // n))]
    pairs = np.concatenate(perms)[:need].reshape(-1, 2)
    f = np.where(np.isnan(fitness), np.inf, fitness)
    a, b = pairs[:, 0], pairs[:, 1]
    return np.where(f[b] < f[a], b, a)


def sbx_spread_factor_cdf(beta: npt.ArrayLike, eta: float) -> FloatArray:
    """CDF of the unbounded SBX spread factor ``beta = |c2 - c1| / |p2 - p1|``.

    Notes
    -----
    Density (Deb & Agrawal 1995 [1]): ``0.5 (eta + 1) beta^eta`` for ``beta <= 1`` and
    ``0.5 (eta + 1) / beta^(eta + 2)`` for ``beta > 1``; so ``F = 0.5 beta^(eta + 1)`` below 1
    and ``1 - 0.5 beta^-(eta + 1)`` above.
    """
    b = np.asarray(beta, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(b <= 1.0, 0.5 * b ** (eta + 1.0), 1.0 - 0.5 * b ** -(eta + 1.0))


def sbx_crossover(
    parent_a: FloatArray,
    parent_b: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    eta: float,
    rng: np.random.Generator,
    crossover_probability: float = 1.0,
    variable_probability: float = 0.5,
) -> tuple[FloatArray, FloatArray]:
    """Bounded simulated binary crossover (SBX) of matched parent pairs.

    Parameters
    ----------
    parent_a, parent_b : ndarray, shape (M, D)
        Mating pairs, row by row.
    lower, upper : ndarray, shape (D,)
        Variable bounds (``lower < upper``).
    eta : float
        Distribution index eta_c; larger gives children closer to the parents.
    rng : numpy.random.Generator
    crossover_probability : float
        Probability that a pair is crossed at all (p_c).
    variable_probability : float
        Probability that each variable of a crossed pair is recombined.

    Returns
    -------
    child_a, child_b : ndarray, shape (M, D)
        Children within ``[lower, upper]``.

    Notes
    -----
    With ``y1 <= y2`` the parents' values, ``u ~ U(0, 1)``, and for each child the bound on its
    side, ``beta = 1 + 2 (y1 - lower) / (y2 - y1)`` (or ``1 + 2 (upper - y2) / (y2 - y1)``),
    ``a = 2 - beta^-(eta + 1)``, ``beta_q = (u a)^(1/(eta+1))`` if ``u <= 1/a`` else
    ``(1 / (2 - u a))^(1/(eta+1))``; ``c1 = (y1 + y2 - beta_q (y2 - y1)) / 2``,
    ``c2 = (y1 + y2 + beta_q (y2 - y1)) / 2``. The bounded ``a`` truncates the spread
    distribution so no child leaves the bounds; far from the bounds ``a -> 2`` and ``beta_q``
    has the density of :func:`sbx_spread_factor_cdf`. Children swap sides with probability 0.5,
    as in pymoo.
    """
    pa = np.asarray(parent_a, dtype=float)
    pb = np.asarray(parent_b, dtype=float)
    if pa.shape != pb.shape or pa.ndim != 2:
        raise ValueError(f"parent_a and parent_b must share shape (M, D), got {pa.shape}, "
                         f"{pb.shape}")
    xl = np.asarray(lower, dtype=float)
    xu = np.asarray(upper, dtype=float)
    m, d = pa.shape
    # one draw per generation step: u, variable mask, side swap (M, D) and pair mask (M, 1)
    return sbx_apply(pa, pb, xl, xu, eta, rng.random((m, 3 * d + 1)), crossover_probability,
                      variable_probability)


def sbx_apply(pa: FloatArray, pb: FloatArray, xl: FloatArray, xu: FloatArray, eta: float,
               r: FloatArray, crossover_probability: float, variable_probability: float,
               ) -> tuple[FloatArray, FloatArray]:
    """SBX of :func:`sbx_crossover` with its uniform draws ``r`` (M, 3 D + 1) given.

    Computed on the whole (M, D) arrays (a few hundred numbers: the call count, not the size,
    is the cost) and selected at the end; entries that are not crossed keep the parents'.
    """
    d = pa.shape[1]
    y1, y2 = np.minimum(pa, pb), np.maximum(pa, pb)
    delta = y2 - y1
    cross = r[:, d:2 * d] < variable_probability
    cross &= r[:, 3 * d:] < crossover_probability
    cross &= delta > _EPS
    if not cross.any():
        return pa.copy(), pb.copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # spread factors toward the lower bound (row 0) and the upper bound (row 1)
        beta = np.empty((2,) + pa.shape)
        np.subtract(y1, xl, out=beta[0])
        np.subtract(xu, y2, out=beta[1])
        beta /= delta
        beta *= 2.0
        beta += 1.0
        ua = np.power(beta, -(eta + 1.0), out=beta)   # alpha = 2 - beta^-(eta+1), in [1, 2]
        np.subtract(2.0, ua, out=ua)
        ua *= r[:, :d]                                 # u alpha, u the same for both children
        # u <= 1/alpha  <=>  u alpha <= 1; else 1 / (2 - u alpha) (u alpha < 2 as u < 1)
        big = ua > 1.0
        np.divide(1.0, 2.0 - ua, out=ua, where=big)
        beta_q = np.power(ua, 1.0 / (eta + 1.0), out=ua)
        beta_q *= delta
        mid = y1 + y2
        beta_q[0] *= -1.0
        beta_q += mid
        beta_q *= 0.5                                  # c1 = (mid - bq1 delta) / 2, c2 = (...)
        np.maximum(beta_q, xl, out=beta_q)             # np.clip's Python wrapper costs 3x
        children = np.minimum(beta_q, xu, out=beta_q)
    swap = r[:, 2 * d:3 * d] < 0.5
    first = np.where(swap, children[1], children[0])
    second = np.where(swap, children[0], children[1])
    return np.where(cross, first, pa), np.where(cross, second, pb)


def polynomial_mutation(
    x: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    eta: float,
    probability: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Bounded polynomial mutation (Deb).

    Parameters
    ----------
    x : ndarray, shape (M, D)
        Individuals (within bounds).
    lower, upper : ndarray, shape (D,)
    eta : float
        Distribution index eta_m.
    probability : float
        Probability that each variable is mutated (p_m).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (M, D)
        Mutated copy within ``[lower, upper]``.

    Notes
    -----
    ``d1 = (x - lower) / (upper - lower)``, ``d2 = (upper - x) / (upper - lower)``,
    ``u ~ U(0, 1)``; for ``u < 0.5``: ``dq = (2u + (1 - 2u)(1 - d1)^(eta+1))^(1/(eta+1)) - 1``,
    else ``dq = 1 - (2(1 - u) + 2(u - 0.5)(1 - d2)^(eta+1))^(1/(eta+1))``;
    ``y = x + dq (upper - lower)``. ``dq`` lies in ``[-d1, d2]`` so y stays in bounds.
    """
    x = np.asarray(x, dtype=float)
    xl = np.asarray(lower, dtype=float)
    xu = np.asarray(upper, dtype=float)
    d = x.shape[-1]
    return pm_apply(x, xl, xu, eta, probability, rng.random(x.shape[:-1] + (2 * d,)))


def pm_apply(x: FloatArray, xl: FloatArray, xu: FloatArray, eta: float, probability: float,
              r: FloatArray) -> FloatArray:
    """PM of :func:`polynomial_mutation` with its uniform draws ``r`` (M, 2 D) given."""
    d = x.shape[-1]
    mutate = r[..., :d] < probability
    y = x.copy()
    if not mutate.any():
        return y
    at = np.nonzero(mutate)
    col = at[-1]
    lo, span = xl[col], (xu - xl)[col]
    xm = x[at]
    u = r[..., d:][at]
    low = u < 0.5
    # 1 - d1 for u < 0.5, 1 - d2 otherwise; d1 = (x - lower) / span, d2 = (upper - x) / span
    one_minus = np.where(low, (xu[col] - xm) / span, (xm - lo) / span)
    val = one_minus ** (eta + 1.0)
    val *= np.where(low, 1.0 - 2.0 * u, 2.0 * (u - 0.5))
    val += np.where(low, 2.0 * u, 2.0 * (1.0 - u))
    val **= 1.0 / (eta + 1.0)
    dq = np.where(low, val - 1.0, 1.0 - val)
    xm += dq * span
    y[at] = np.minimum(np.maximum(xm, lo, out=xm), lo + span, out=xm)
    return y
