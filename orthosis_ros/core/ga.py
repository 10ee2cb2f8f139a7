"""Real-coded genetic algorithm: pure, vectorised operators and a minimising loop.

The paper (§IV, §V-C) optimises the four-bar with a real-coded GA: tournament selection,
simulated binary crossover (SBX, [1]) and polynomial mutation (PM, [2]). Each operator is a
pure function of whole arrays (:mod:`orthosis_ros.core.ga_operators`, importable from here too);
randomness comes in as ``rng: np.random.Generator`` so a seed fixes a run. Here: the settings,
the loop over K independent runs at once, clearing survival and the budgeted polish.

References
----------
.. [1] K. Deb and R. B. Agrawal, "Simulated binary crossover for continuous search space",
   Complex Systems 9 (1995) 115-148.
.. [2] K. Deb and M. Goyal, "A combined genetic adaptive search (GeneAS) for engineering
   design", Computer Science and Informatics 26 (1996) 30-45.
.. [3] K. Deb, "An efficient constraint handling method for genetic algorithms", Comput.
   Methods Appl. Mech. Eng. 186 (2000) 311-338 (feasibility rules).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np
import numpy.typing as npt

# the operators live in their own module; their names stay importable from here
from orthosis_ros.core.ga_operators import (binary_tournament, pm_apply,  # noqa: F401
                                            polynomial_mutation, sbx_apply, sbx_crossover,
                                            sbx_spread_factor_cdf)

__all__ = [
    "GASettings",
    "GAResult",
    "binary_tournament",
    "sbx_crossover",
    "polynomial_mutation",
    "sbx_spread_factor_cdf",
    "run_ga",
    "run_ga_batch",
    "polish",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GASettings:
    """Validated GA settings.

    Attributes
    ----------
    population_size : int
        N, even number of individuals (>= 4).
    generations : int
        G_max, generations after the initial population (>= 1).
    crossover_probability : float
        p_c, probability that a mating pair is crossed (paper: 0.7).
    mutation_probability : float
        p_m, probability that each variable of a child is mutated (paper: 0.03).
    eta_crossover : float
        SBX distribution index eta_c (pymoo default 15).
    eta_mutation : float
        PM distribution index eta_m (pymoo default 20).
    sbx_variable_probability : float
        Probability that a variable of a crossed pair is recombined (pymoo: 0.5).
    eliminate_duplicates : bool
        Drop children equal to a population member or to an earlier child and mate again
        (pymoo's GA default, ``eliminate_duplicates=True``); without it, the ~(1 - p_c)
        (1 - p_m)^D share of children that are exact parent copies crowds the population.
    duplicate_retries : int
        Extra matings at most per generation to replace duplicates (pymoo: 100).
    restart_on_collapse : bool
        Additions to the paper's GA, off by default (see :func:`run_ga_batch`, Notes): when
        the population has collapsed (every variable's spread below ``collapse_spread`` of
        its range), the next generation's N evaluations go to a fresh uniform population
        that keeps the ``restart_elites`` best individuals.
    collapse_spread : float
        Standard deviation over the population, as a share of the variable's range, below
        which (for every variable) the population counts as collapsed.
    restart_elites : int
        Best individuals carried into a restarted population; with 0 the restart is a fresh
        independent start and the best so far is kept aside (elitism holds either way).
    polish_share : float
        Share of the evaluation budget N (G + 1) given to a bounded local polish of the best
        individual (scipy's Nelder-Mead) after a GA that is shortened by as many
        generations; 0 for none. Every polish evaluation counts in the budget.
    niche_radius : float
        Diversity keeping in the survival (clearing, Petrowski 1996): of the pooled parents
        and children, one that lies within this distance (in the unit box of the variables'
        ranges) of a better one survives only after all that do not; 0 for plain truncation.
    polish_starts : int
        The polish starts from this many of the final population's best, each at least
        ``niche_radius`` from the better ones (niche leaders), the budget split evenly.
    """

    population_size: int = 116
    generations: int = 150
    crossover_probability: float = 0.7
    mutation_probability: float = 0.03
    eta_crossover: float = 15.0
    eta_mutation: float = 20.0
    sbx_variable_probability: float = 0.5
    eliminate_duplicates: bool = True
    duplicate_retries: int = 20
    restart_on_collapse: bool = False
    collapse_spread: float = 1e-3
    restart_elites: int = 1
    polish_share: float = 0.0
    niche_radius: float = 0.0
    polish_starts: int = 1

    def __post_init__(self) -> None:
        if int(self.population_size) != self.population_size or self.population_size < 4:
            raise ValueError(f"population_size must be an integer >= 4, got "
                             f"{self.population_size}")
        if self.population_size % 2:
            raise ValueError(f"population_size must be even, got {self.population_size}")
        if int(self.generations) != self.generations or self.generations < 1:
            raise ValueError(f"generations must be an integer >= 1, got {self.generations}")
        for name in ("crossover_probability", "mutation_probability",
                     "sbx_variable_probability"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if int(self.duplicate_retries) != self.duplicate_retries or self.duplicate_retries < 0:
            raise ValueError(f"duplicate_retries must be an integer >= 0, got "
                             f"{self.duplicate_retries}")
        for name in ("eta_crossover", "eta_mutation"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.collapse_spread < 1.0:
            raise ValueError(f"collapse_spread must be in (0, 1), got {self.collapse_spread}")
        if (int(self.restart_elites) != self.restart_elites
                or not 0 <= self.restart_elites < self.population_size):
            raise ValueError(f"restart_elites must be an integer in [0, population_size), got "
                             f"{self.restart_elites}")
        if int(self.polish_starts) != self.polish_starts or self.polish_starts < 1:
            raise ValueError(f"polish_starts must be an integer >= 1, got {self.polish_starts}")
        if not 0.0 <= self.niche_radius < 1.0:
            raise ValueError(f"niche_radius must be in [0, 1), got {self.niche_radius}")
        if not 0.0 <= self.polish_share < 1.0:
            raise ValueError(f"polish_share must be in [0, 1), got {self.polish_share}")

    @property
    def budget(self) -> int:
        """Objective evaluations of a run: N (G + 1), the polish included."""
        return self.population_size * (self.generations + 1)

    @property
    def ga_generations(self) -> int:
        """Generations the GA runs before the polish takes the rest of the budget."""
        if self.polish_share == 0.0:
            return self.generations
        return max(1, int(np.floor((1.0 - self.polish_share) * (self.generations + 1))) - 1)


@dataclass(frozen=True)
class GAResult:
    """Outcome of :func:`run_ga`.

    Attributes
    ----------
    x : ndarray, shape (D,)
        Best individual found.
    fitness : float
        Its fitness (penalised objective; lower is better).
    history_best : ndarray, shape (G + 1,)
        Best fitness after each generation (index 0: initial population).
    history_mean_feasible : ndarray, shape (G + 1,)
        Mean fitness of the individuals with ``fitness < feasible_below`` (NaN if none).
    evaluations : int
        Objective evaluations (individuals).
    population : ndarray, shape (N, D)
        Final population, sorted best first.
    population_fitness : ndarray, shape (N,)
    restarts : int
        Restarts on collapse.
    polish_evaluations : int
        Evaluations spent by the local polish (included in ``evaluations``).
    ga_fitness : float
        Best fitness the GA reached before the polish.
    """

    x: FloatArray
    fitness: float
    history_best: FloatArray
    history_mean_feasible: FloatArray
    evaluations: int
    population: FloatArray
    population_fitness: FloatArray = field(repr=False)
    restarts: int = 0
    polish_evaluations: int = 0
    ga_fitness: float = float("nan")


def _offspring(pops: FloatArray, fits: FloatArray, n_children: int, xl: FloatArray,
               xu: FloatArray, settings: GASettings,
               rngs: Sequence[np.random.Generator]) -> FloatArray:
    """Tournament, SBX and PM: ``n_children`` (even) children of each of K populations.

    Each run's uniform draws come from its own generator, in the order of the operators
    (tournament permutations, SBX, PM); the arithmetic is then done for all K runs at once,
    element by element, so run k's children do not depend on the other runs.
    """
    k, n, d = pops.shape
    m = n_children
    need = 2 * m
    copies = -(-need // n)
    base = np.empty((copies, n), dtype=np.intp)
    base[:] = np.arange(n)
    pairs = np.empty((k, copies * n), dtype=np.intp)
    r_sbx = np.empty((k, m // 2, 3 * d + 1))
    r_pm = np.empty((k, m, 2 * d))
    for j, rng in enumerate(rngs):
        # pymoo's tournament pairing: consecutive entries of concatenated permutations
        pairs[j] = rng.permuted(base, axis=1).ravel()
        pairs[j] += j * n                                         # flat index into (K N)
        rng.random(out=r_sbx[j])
        rng.random(out=r_pm[j])
    f = fits.ravel()                                              # NaN-free (see run_ga_batch)
    a, b = pairs[:, 0:need:2], pairs[:, 1:need:2]
    winner = np.where(f[b] < f[a], b, a)                          # (K, m), ties to the first
    parents = pops.reshape(-1, d)[winner]                         # (K, m, D)
    child_a, child_b = sbx_apply(
        parents[:, 0::2].reshape(-1, d), parents[:, 1::2].reshape(-1, d), xl, xu,
        settings.eta_crossover, r_sbx.reshape(-1, 3 * d + 1), settings.crossover_probability,
        settings.sbx_variable_probability)
    children = np.empty((k, m, d))
    children[:, 0::2] = child_a.reshape(k, m // 2, d)
    children[:, 1::2] = child_b.reshape(k, m // 2, d)
    return pm_apply(children.reshape(-1, d), xl, xu, settings.eta_mutation,
                     settings.mutation_probability, r_pm.reshape(-1, 2 * d)).reshape(k, m, d)


def _first_occurrence(rows: FloatArray) -> npt.NDArray[np.bool_]:
    """True for each row of ``rows`` (K, D) not equal to an earlier row.

    Rows are compared through one float key each, their dot product with fixed irrational
    weights: equal rows give equal keys; two different rows of the same key (which would
    only cost one extra mating) need an exact coincidence of measure zero.
    """
    weights = np.sqrt(np.arange(2.0, 2.0 + rows.shape[1])) + np.pi
    _, first = np.unique(rows @ weights, return_index=True)
    mask = np.zeros(rows.shape[0], dtype=bool)
    mask[first] = True
    return mask


def _new_offspring(pops: FloatArray, fits: FloatArray, xl: FloatArray, xu: FloatArray,
                   settings: GASettings, rngs: Sequence[np.random.Generator]) -> FloatArray:
    """N children per run; with duplicate elimination, none equal to a parent or another."""
    k, n, _ = pops.shape
    if not settings.eliminate_duplicates:
        return _offspring(pops, fits, n, xl, xu, settings, rngs)
    # ~(1 - p_c) of the children are parent copies: mate 2 N at once and keep the first N
    # new ones, so that a retry (one more operator pass) is rarely needed
    size = 2 * n
    batch = _offspring(pops, fits, size + size % 2, xl, xu, settings, rngs)
    out = np.empty_like(pops)
    for j in range(k):
        pop, children = pops[j], batch[j]
        kept = children[_first_occurrence(np.concatenate([pop, children]))[n:]]
        for _ in range(settings.duplicate_retries):
            if kept.shape[0] >= n:
                break
            missing = n - kept.shape[0]
            # mate more than are missing: a retry costs its call overhead, not its size
            size = max(2 * missing, n // 4)
            children = _offspring(pops[j:j + 1], fits[j:j + 1], size + size % 2, xl, xu,
                                  settings, rngs[j:j + 1])[0]
            new = _first_occurrence(np.concatenate([pop, kept, children]))[n + kept.shape[0]:]
            kept = np.concatenate([kept, children[new]])
        if kept.shape[0] < n:  # a collapsed population: pad with (evaluated) repeats
            kept = np.concatenate([kept, children[: n - kept.shape[0]]])
        out[j] = kept[:n]
    return out


def run_ga_batch(
    fitness_fn: Callable[[FloatArray], FloatArray],
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    settings: GASettings,
    rngs: Sequence[np.random.Generator],
    feasible_below: float = np.inf,
    progress: Optional[Callable[[int, float], None]] = None,
) -> list[GAResult]:
    """Run K independent GAs (one per generator) with one objective call per generation.

    Parameters
    ----------
    fitness_fn : callable
        ``fitness_fn(X)`` with X of shape (P, D) returns shape (P,): the K populations are
        stacked (P = K N) and evaluated in one call. Constraints must already be folded into
        the fitness (e.g. by Deb's feasibility rule as a static penalty, see
        :mod:`orthosis_ros.core.optimizer`). It must score each row on its own, so that run
        k's result does not depend on the other runs.
    lower, upper : array_like, shape (D,)
        Bounds.
    settings : GASettings
    rngs : sequence of numpy.random.Generator
        One per run and the only source of its randomness: run k of a batch is identical to
        ``run_ga(..., rngs[k])`` alone.
    feasible_below : float
        Fitness values below this count as feasible for ``history_mean_feasible``.
    progress : callable, optional
        Called as ``progress(generation, best_fitness_over_the_runs)`` after each generation.

    Returns
    -------
    list of GAResult
        One per generator, in order.

    Notes
    -----
    One generation of each run: N parents by binary tournament (pymoo's permutation pairing),
    paired in order; SBX with probability p_c per pair; PM with probability p_m per variable;
    with ``settings.eliminate_duplicates`` (pymoo's GA default), children equal to a member
    of the population or to an earlier child are dropped and mating repeats until there are
    N new ones (2 N are mated at once, the first N new ones kept). The uniform draws of each
    run come from its own generator and the arithmetic is element by element, so a run in a
    batch equals the run alone. Elitism is (mu + lambda) truncation as in pymoo's ``GA``
    (``FitnessSurvival``): parents and children are pooled and the best N survive (a stable
    sort: parents win ties), so the best individual is never lost and the history of the
    best fitness is non-increasing.
    """
    xl = np.asarray(lower, dtype=float)
    xu = np.asarray(upper, dtype=float)
    if xl.shape != xu.shape or xl.ndim != 1 or not np.all(xl < xu):
        raise ValueError("lower and upper must be 1-D of one shape with lower < upper")
    rngs = list(rngs)
    if not rngs:
        raise ValueError("rngs must hold at least one generator")
    k, n, d = len(rngs), settings.population_size, xl.size
    span = xu - xl

    def evaluate(x: FloatArray) -> FloatArray:
        f = np.asarray(fitness_fn(x.reshape(k * n, d)), dtype=float).reshape(k, n)
        f[np.isnan(f)] = np.inf
        return f

    pop = np.stack([xl + r.random((n, d)) * span for r in rngs])
    fit = evaluate(pop)
    best_hist = np.empty((k, settings.generations + 1))
    mean_hist = np.empty((k, settings.generations + 1))

    archive_x = pop[np.arange(k), np.argmin(fit, axis=1)].copy()
    archive_f = fit.min(axis=1)

    def record(g: int) -> None:
        better = fit.min(axis=1) < archive_f
        archive_x[better] = pop[better, np.argmin(fit, axis=1)[better]]
        archive_f[better] = fit.min(axis=1)[better]
        best_hist[:, g] = archive_f
        ok = fit < feasible_below
        with np.errstate(invalid="ignore"):
            mean_hist[:, g] = np.where(ok, fit, 0.0).sum(axis=1) / ok.sum(axis=1)

    record(0)
    pool = np.empty((k, 2 * n, d))
    pool_fit = np.empty((k, 2 * n))
    rows = np.arange(k)[:, None]
    restart = np.zeros(k, dtype=bool)
    restarts = np.zeros(k, dtype=int)
    elites = settings.restart_elites
    generations = settings.ga_generations
    for g in range(1, generations + 1):
        children = _new_offspring(pop, fit, xl, xu, settings, rngs)
        for j in np.flatnonzero(restart):
            # this generation's evaluations go to a fresh population (and the elites)
            children[j, elites:] = xl + rngs[j].random((n - elites, d)) * span
            children[j, :elites] = pop[j, :elites]
        child_fit = evaluate(children)
        pool[:, :n], pool[:, n:] = pop, children
        pool_fit[:, :n], pool_fit[:, n:] = fit, child_fit
        if settings.niche_radius > 0.0:
            keep = _clearing_order(pool, pool_fit, span, settings.niche_radius)[:, :n]
        else:
            keep = np.argsort(pool_fit, axis=1, kind="stable")[:, :n]
        new_pop, new_fit = pool[rows, keep], pool_fit[rows, keep]
        for j in np.flatnonzero(restart):
            order = np.argsort(child_fit[j], kind="stable")
            new_pop[j], new_fit[j] = children[j, order], child_fit[j, order]
        restarts += restart
        pop, fit = new_pop, new_fit
        record(g)
        if settings.restart_on_collapse:
            spread = (pop.std(axis=1) / span).max(axis=1)
            restart = spread < settings.collapse_spread
        if progress is not None:
            progress(g, float(fit[:, 0].min()))
    results = []
    for j in range(k):
        order = np.argsort(fit[j], kind="stable")
        x_best, f_best = pop[j, order[0]].copy(), float(fit[j, order[0]])
        if archive_f[j] < f_best:
            x_best, f_best = archive_x[j].copy(), float(archive_f[j])
        polish_used = 0
        ga_best = f_best
        if settings.polish_share > 0.0:
            total = settings.budget - n * (generations + 1)
            starts = _leaders(pop[j, order], span, settings.niche_radius,
                              settings.polish_starts)
            fits = fit[j, order][starts]
            for m, i in enumerate(starts):
                share = (total - polish_used) // (len(starts) - m)
                x_m, f_m, used = polish(fitness_fn, pop[j, order[i]], float(fits[m]), xl, xu,
                                        share)
                polish_used += used
                if f_m < f_best:
                    x_best, f_best = x_m, f_m
        results.append(GAResult(
            x=x_best,
            fitness=f_best,
            history_best=best_hist[j, :generations + 1].copy(),
            history_mean_feasible=mean_hist[j, :generations + 1].copy(),
            evaluations=n * (generations + 1) + polish_used,
            population=pop[j, order],
            population_fitness=fit[j, order],
            restarts=int(restarts[j]),
            polish_evaluations=polish_used,
            ga_fitness=ga_best,
        ))
    return results


def _clearing_order(pool: FloatArray, pool_fit: FloatArray, span: FloatArray,
                    radius: float) -> npt.NDArray[np.intp]:
    """Survival order of K pools (K, M, D): uncleared by fitness, then cleared by fitness.

    An individual is cleared when a better one (earlier in the stable fitness order) lies
    within ``radius`` of it in the unit box; the best is never cleared, so elitism holds.
    """
    order = np.argsort(pool_fit, axis=1, kind="stable")
    rows = np.arange(pool.shape[0])[:, None]
    unit = pool[rows, order] / span
    sq = np.einsum("kmd,kmd->km", unit, unit)
    dist2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.matmul(unit, unit.transpose(0, 2, 1))
    close = np.tril(dist2 < radius * radius, -1).any(axis=2)          # (K, M)
    rank = np.argsort(close, axis=1, kind="stable")                   # False first, stable
    return order[rows, rank]


def _leaders(pop: FloatArray, span: FloatArray, radius: float, count: int) -> list[int]:
    """Indices (into the best-first ``pop``) of up to ``count`` mutually distant best ones."""
    chosen = [0]
    unit = pop / span
    for i in range(1, pop.shape[0]):
        if len(chosen) >= count:
            break
        if np.min(np.sum((unit[chosen] - unit[i]) ** 2, axis=1)) >= radius * radius:
            chosen.append(i)
    return chosen


class _BudgetSpent(Exception):
    """Raised inside the polish when its evaluation budget is used up."""


def polish(fitness_fn: Callable[[FloatArray], FloatArray], x0: FloatArray, f0: float,
           lower: FloatArray, upper: FloatArray, max_evaluations: int,
           initial_step: float = 0.02) -> tuple[FloatArray, float, int]:
    """Bounded Nelder-Mead from ``x0`` on ``fitness_fn`` within an exact evaluation budget.

    Parameters
    ----------
    fitness_fn : callable
        As for :func:`run_ga` (called here with one row at a time).
    x0 : ndarray, shape (D,)
        Start (the GA's best); ``f0`` its fitness.
    lower, upper : ndarray, shape (D,)
    max_evaluations : int
        Evaluations allowed; the polish stops when they are spent (never more).
    initial_step : float
        Edge of the initial simplex as a share of each variable's range.

    Returns
    -------
    x, fitness, evaluations : ndarray, float, int
        The best point seen (``x0`` if nothing better), its fitness and the evaluations used.

    Notes
    -----
    The penalised fitness jumps at the feasibility boundary, where a gradient method has
    nothing to follow; Nelder-Mead only compares values, and scipy's bounded variant keeps
    the simplex in the box. The best point seen is kept, so the polish never loses ground.
    """
    from scipy.optimize import minimize

    best = [np.asarray(x0, dtype=float).copy(), float(f0)]
    used = [0]
    if max_evaluations <= 0:
        return best[0], best[1], 0

    def f(x: FloatArray) -> float:
        if used[0] >= max_evaluations:
            raise _BudgetSpent
        used[0] += 1
        value = float(np.asarray(fitness_fn(np.asarray(x, dtype=float)[None, :]))[0])
        if not np.isfinite(value):
            value = np.inf
        if value < best[1]:
            best[0], best[1] = np.array(x, dtype=float), value
        return value

    span = upper - lower
    x0 = np.clip(best[0], lower, upper)
    step = np.diag(initial_step * span)
    vertices = x0 + step
    # a vertex past an upper bound steps down instead
    vertices = np.where(vertices > upper, x0 - step, vertices)
    simplex = np.vstack([x0, vertices])
    try:
        minimize(f, x0, method="Nelder-Mead", bounds=list(zip(lower, upper)),
                 options={"initial_simplex": simplex, "maxfev": max_evaluations,
                          "xatol": 1e-9, "fatol": 1e-12, "adaptive": True})
    except _BudgetSpent:
        pass
    return best[0], best[1], used[0]


def run_ga(
    fitness_fn: Callable[[FloatArray], FloatArray],
    lower: npt.ArrayLike,
    upper: npt.ArrayLike,
    settings: GASettings,
    rng: np.random.Generator,
    feasible_below: float = np.inf,
    progress: Optional[Callable[[int, float], None]] = None,
) -> GAResult:
    """Minimise ``fitness_fn`` with a real-coded GA (one run of :func:`run_ga_batch`).

    Parameters
    ----------
    fitness_fn : callable
        ``fitness_fn(X)`` with X of shape (P, D) returns shape (P,): the whole population is
        evaluated in one call.
    lower, upper : array_like, shape (D,)
        Bounds.
    settings : GASettings
    rng : numpy.random.Generator
        The only source of randomness: the same seed gives the same run.
    feasible_below : float
        Fitness values below this count as feasible for ``history_mean_feasible``.
    progress : callable, optional
        Called as ``progress(generation, best_fitness)`` after each generation.

    Returns
    -------
    GAResult
    """
    return run_ga_batch(fitness_fn, lower, upper, settings, [rng], feasible_below,
                        progress)[0]
