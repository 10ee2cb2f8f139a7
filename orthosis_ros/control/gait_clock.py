"""The gait clock (pure, no rclpy): tick ``k`` at ``k / rate_hz``, start/stop/pause, cycles.

What the gait-phase node publishes each tick and what the control loop's first step computes:
the tick's total time, in-cycle time (on the grid ``kc / rate_hz`` the controller's, the
plant's and the safety logic's tables use), cycle fraction, stance side, contact phase index
and cycle count. The reference gait is evaluated once, vectorised, on the tick grid of one
cycle (one sample costs ~0.5 ms, half of a 1 kHz period), so a tick only reads a row.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.analysis import gait_samples
from ..core.body import BodyModel
from ..core.gait import CONTACT_PHASES, GaitSamples, GaitSpec, evaluate_gait

__all__ = ["PHASE_LABELS", "PhaseTick", "GaitClock", "ticks_per_cycle"]

#: the fields of :class:`PhaseTick` after the tick indices, as ``gait/phase`` labels them
PHASE_LABELS = ("t_s", "t_cycle_s", "cycle_fraction", "stance_right", "contact_index", "cycle")


class PhaseTick(NamedTuple):
    """One tick of the clock. ``k``: ticks since the start (or the last stop); ``kc``: the row
    of one cycle's grid; the rest as :data:`PHASE_LABELS` (s, s, 1, 0/1, index, count)."""

    k: int
    kc: int
    t_s: float
    t_cycle_s: float
    cycle_fraction: float
    stance_right: float
    contact_index: float
    cycle: float


def ticks_per_cycle(cycle_time_s: float, rate_hz: float) -> int:
    """Whole ticks in one cycle; ValueError naming both when the product is not whole."""
    x = cycle_time_s * rate_hz
    n = int(round(x))
    if n < 1 or abs(x - n) > 1e-6:
        raise ValueError(f"cycle_time_s * rate_hz must be a whole number of ticks, got "
                         f"{cycle_time_s!r} s * {rate_hz!r} Hz = {x!r}")
    return n


class GaitClock:
    """Tick counter of the gait with the reference on its grid.

    Parameters
    ----------
    gait : GaitSpec
        The gait (its cycle time already applied).
    rate_hz : float
        Tick rate (Hz); ``gait.cycle_time_s * rate_hz`` must be whole.
    cycles : int
        Stop after this many cycles; 0 runs until stopped.
    running : bool
        Whether the clock runs from the start (``autostart``).
    body : BodyModel or None
        Needed for a rollover gait, whose contact phases come from where the feet are (the
        body's sole geometry); the paper's contact model needs none.
    """

    def __init__(self, gait: GaitSpec, rate_hz: float, cycles: int = 0,
                 running: bool = True, body: BodyModel | None = None) -> None:
        self.gait, self.rate_hz, self.cycles = gait, float(rate_hz), int(cycles)
        self.n_per_cycle = ticks_per_cycle(gait.cycle_time_s, rate_hz)
        #: the tick grid of one cycle (s) and the reference gait on it
        self.t_grid_s = np.arange(self.n_per_cycle) / self.rate_hz
        self.reference: GaitSamples = (
            evaluate_gait(gait, self.t_grid_s) if body is None
            else gait_samples(body, gait, self.t_grid_s, close=False))
        contact = [float(CONTACT_PHASES.index(str(c))) for c in self.reference.contact]
        self.rows = [(float(self.reference.stance_right[k]), contact[k])
                     for k in range(self.n_per_cycle)]
        self.k = 0
        self.running = bool(running)
        self.finished = False

    def start(self) -> str:
        """Run from the current tick; after a run finished its cycles, from tick 0 again (as
        the gait-phase node)."""
        if self.finished:
            self.k, self.finished, self.running = 0, False, True
            return "restarted at tick 0 (the previous run had finished its cycles)"
        self.running = True
        return f"started at tick {self.k}"

    def stop(self) -> str:
        """Stop and reset the phase to tick 0."""
        self.running, self.k = False, 0
        return "stopped; phase reset to 0"

    def pause(self, paused: bool) -> str:
        """Hold (``paused``) or resume at the current tick."""
        self.running = not paused
        return "paused" if paused else "resumed"

    def tick(self) -> PhaseTick | None:
        """This tick's phase, and advance; None while stopped, paused or finished (a run of
        ``cycles`` ends here, as the node's timer found it)."""
        if not self.running:
            return None
        n = self.n_per_cycle
        if self.cycles and self.k >= self.cycles * n:
            self.running, self.finished = False, True
            return None
        k = self.k
        kc = k % n
        stance_right, contact = self.rows[kc]
        self.k = k + 1
        return PhaseTick(k, kc, k / self.rate_hz, kc / self.rate_hz, kc / n, stance_right,
                         contact, float(k // n))
