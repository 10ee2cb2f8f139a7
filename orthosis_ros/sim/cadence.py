"""The simulated wearer's cadence over time: a piecewise-linear factor of the gait's nominal
cadence (:class:`CadenceSchedule`) and its text form (:func:`parse_cadence_schedule`, e.g.
``step:1.0,1.25@8s``), as ``--cadence-schedule`` and the driver's ``cadence_schedule``
parameter give it (pure numpy, no rclpy; :mod:`orthosis_ros.sim.wearer` walks by it).
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CadenceSchedule", "parse_cadence_schedule"]

_MAX_FACTOR = 3.0


@dataclass(frozen=True)
class CadenceSchedule:
    """Cadence factor (of the nominal cadence) over time, piecewise linear.

    ``knots_t_s`` non-decreasing; equal neighbouring times are a step (the factor after it
    holds from that time on). Before the first knot and after the last the factor is constant.
    """

    knots_t_s: tuple[float, ...]
    knots_factor: tuple[float, ...]
    spec: str = ""

    def __post_init__(self) -> None:
        t, f = np.asarray(self.knots_t_s, float), np.asarray(self.knots_factor, float)
        if t.size == 0 or t.size != f.size:
            raise ValueError("cadence schedule: needs as many factors as times, at least one")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
            raise ValueError("cadence schedule: times and factors must be finite")
        if np.any(np.diff(t) < 0):
            raise ValueError(f"cadence schedule {self.spec!r}: times must not decrease")
        if np.any(f < 0) or np.any(f > _MAX_FACTOR):
            raise ValueError(
                f"cadence schedule {self.spec!r}: factors must lie in [0, {_MAX_FACTOR}]")
        # integral of the factor up to each knot (trapezoids; a step adds nothing)
        cum = np.concatenate([[0.0], np.cumsum(np.diff(t) * (f[1:] + f[:-1]) / 2)])
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_f", f)
        object.__setattr__(self, "_cum", cum)
        # plain-float copies for the per-tick path (at)
        object.__setattr__(self, "_tl", [float(x) for x in t])
        object.__setattr__(self, "_fl", [float(x) for x in f])
        object.__setattr__(self, "_cl", [float(x) for x in cum])
        object.__setattr__(self, "_zero", self._at_from_first(0.0)[0])

    def _at_from_first(self, t: float) -> tuple[float, float, float]:
        tl, fl, cl = self._tl, self._fl, self._cl
        if t < tl[0]:
            return (t - tl[0]) * fl[0], fl[0], 0.0
        k = bisect.bisect_right(tl, t) - 1
        if k + 1 < len(tl) and tl[k + 1] > tl[k]:
            slope = (fl[k + 1] - fl[k]) / (tl[k + 1] - tl[k])
        else:
            slope = 0.0
        d = t - tl[k]
        return cl[k] + fl[k] * d + 0.5 * slope * d * d, fl[k] + slope * d, slope

    def at(self, t_s: float) -> tuple[float, float, float]:
        """``(integral(t), factor(t), factor_rate(t))`` at one time, in plain floats (the same
        numbers as the array methods, without their per-call numpy cost)."""
        i, f, r = self._at_from_first(float(t_s))
        return i - self._zero, f, r

    @classmethod
    def constant(cls, factor: float = 1.0) -> CadenceSchedule:
        return cls((0.0,), (float(factor),), f"constant:{factor}")

    def _segment(self, t: NDArray) -> NDArray:
        # the last knot at or before t: a step at t_k applies from t_k on
        return np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, self._t.size - 1)

    def factor(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """Cadence factor at times ``t_s`` (right-continuous at steps)."""
        t = np.asarray(t_s, dtype=float)
        k = self._segment(t)
        k1 = np.minimum(k + 1, self._t.size - 1)
        dt = self._t[k1] - self._t[k]
        w = np.where(dt > 0, (t - self._t[k]) / np.where(dt > 0, dt, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)
        return self._f[k] + w * (self._f[k1] - self._f[k])

    def factor_rate(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """Time derivative of the factor (1/s), zero on holds and (away from them) at steps."""
        t = np.asarray(t_s, dtype=float)
        k = self._segment(t)
        k1 = np.minimum(k + 1, self._t.size - 1)
        dt = self._t[k1] - self._t[k]
        inside = (dt > 0) & (t >= self._t[k]) & (t < self._t[k1])
        return np.where(inside, (self._f[k1] - self._f[k]) / np.where(dt > 0, dt, 1.0), 0.0)

    def _from_first_knot(self, t: NDArray) -> NDArray:
        # int_{t_0}^t f, the factor held at f_0 before the first knot
        k = self._segment(t)
        d = t - self._t[k]
        slope = self.factor_rate(t)  # the ramp's slope on segment k, else 0
        inside = self._cum[k] + self._f[k] * d + 0.5 * slope * d * d
        return np.where(t < self._t[0], (t - self._t[0]) * self._f[0], inside)

    def integral(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """``int_0^t f dt`` (s), in closed form: trapezoids up to the segment, then the
        segment's linear factor integrated exactly."""
        t = np.asarray(t_s, dtype=float)
        return self._from_first_knot(t) - self._from_first_knot(np.array(0.0))


_NUM = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"
_TIME = rf"({_NUM})s?"
_KINDS = ("constant", "step", "ramp", "stop", "schedule")


def parse_cadence_schedule(spec: str) -> CadenceSchedule:
    """Parse a cadence schedule such as ``step:1.0,1.25@8s``.

    Grammar: ``[kind:]f0[,f@t | ,f@t1-t2]...``. ``f0`` is the factor from the start; ``f@t``
    steps to ``f`` at ``t`` seconds; ``f@t1-t2`` ramps linearly to ``f`` between ``t1`` and
    ``t2``. Factors are of the gait's nominal cadence, in ``[0, 3]``; 0 is standing still.
    ``kind`` (constant, step, ramp, stop, schedule) only names the shape, e.g.
    ``stop:1.0,0@10s-11s,1.0@16s-17s``.

    Raises
    ------
    ValueError
        Naming the piece that does not parse and the form expected.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("cadence schedule: empty; expected e.g. 'step:1.0,1.25@8s'")
    text = spec.strip()
    kind = "schedule"
    if ":" in text:
        kind, text = (s.strip() for s in text.split(":", 1))
        if kind not in _KINDS:
            raise ValueError(f"cadence schedule {spec!r}: unknown kind {kind!r}; "
                             f"allowed {', '.join(_KINDS)}")
    pieces = [p.strip() for p in text.split(",")]
    if not re.fullmatch(_NUM, pieces[0]):
        raise ValueError(f"cadence schedule {spec!r}: first piece {pieces[0]!r} must be the "
                         "starting factor, a number such as 1.0")
    ts, fs = [0.0], [float(pieces[0])]
    for p in pieces[1:]:
        m = re.fullmatch(rf"({_NUM})@{_TIME}(?:-{_TIME})?", p)
        if not m:
            raise ValueError(f"cadence schedule {spec!r}: piece {p!r} must be 'factor@time' "
                             "(a step) or 'factor@start-end' (a ramp), times in s")
        f, t1, t2 = float(m.group(1)), float(m.group(2)), m.group(3)
        if t1 < ts[-1]:
            raise ValueError(f"cadence schedule {spec!r}: piece {p!r} starts at {t1} s, "
                             f"before the previous change ends ({ts[-1]} s)")
        if t2 is None:
            ts += [t1, t1]
        else:
            t2 = float(t2)
            if t2 <= t1:
                raise ValueError(f"cadence schedule {spec!r}: ramp {p!r} must end after it "
                                 "starts")
            ts += [t1, t2]
        fs += [fs[-1], f]
    if kind == "constant" and len(pieces) > 1:
        raise ValueError(f"cadence schedule {spec!r}: 'constant' takes one factor")
    return CadenceSchedule(tuple(ts), tuple(fs), spec)
