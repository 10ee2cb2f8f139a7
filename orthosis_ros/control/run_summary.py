"""The figures of one control run, computed as its samples come, in bounded memory: knee
tracking error, peak torques, dynamics compute time, minimum DBM, assist share, the safety
states (:class:`RunSummary`), and the estimated gait phase against the wearer's truth
(:class:`PhaseErrorStats`; :func:`phase_errors` for whole arrays).

ROS-free, as the rest of ``control``: ``orthosis bringup``'s recorder node
(:class:`orthosis_ros.nodes.summary_recorder.SummaryRecorder`) feeds it plain numbers and
arrays. numpy is imported inside the functions (bringup refuses a bad params file before
numpy is imported). Nothing here grows with the run's length (issue 15 item 11: bringup's
process flat within 5 MB over 5 min at 500 Hz): every store has a size fixed at construction.
"""

from __future__ import annotations

import collections
import math
import random

__all__ = ["RunSummary", "PhaseErrorStats", "BlockSums", "phase_errors", "PENDING",
           "RECONVERGED_PCT"]

#: unpaired messages of one stream kept waiting for their partner (:class:`RunSummary`,
#: :class:`PhaseErrorStats`): 2 s at 500 Hz, far past any delivery delay the stale-input limits
#: let a run survive (150 ms at most). About 270 B each (tracemalloc), so bringup's four such
#: stores hold 1.1 MB when full; at the former 4096 they took 4.4 MB, the whole of a 500 Hz
#: multi run's 4.1 MB growth after a stale_input trip (benchmarks/bench_memory.py)
PENDING = 1024

#: the phase error (% of a cycle) under which the estimate counts as re-converged (issue 11:
#: back under 3 % within 2 strides of a 25 % cadence step)
RECONVERGED_PCT = 3.0


class RunSummary:
    """The figures of the bringup summary, kept in bounded memory over any run length.

    A bringup at 500 Hz used to keep every command, joint state and output row in dicts and
    lists (about 45 MB/min of growth, benchmarks/bench_memory.py): here each sample updates
    sums, peaks and minima as it comes, and only what cannot be streamed is stored, in space
    fixed at the start:

    - reference knee angles wait, by stamp, for the joint state answering them (and joint
      states for their command, which a multi-process run can deliver first), at most
      ``pending`` of each (oldest dropped: a sample whose partner was lost, or is more than
      :data:`PENDING` messages late, 2 s at 500 Hz: each waiting one holds about 270 B, and
      a run whose commands stop after a trip while its joint states go on fills the store);
    - the dynamics compute times, for their percentiles, in ``min(capacity,``
      :attr:`MAX_COMPUTE_SAMPLES` ``)`` floats filled at construction: every sample while
      they fit (exact percentiles), then a uniform sample of all of them (reservoir
      sampling, Vitter's algorithm R, seeded by ``seed``: the same run gives the same
      figures);
    - the safety states as changes, at most :attr:`MAX_STATES` (then counted only).
    """

    MAX_STATES = 1000
    #: compute-time samples kept at most (2 MiB; 8.7 min at 500 Hz all kept)
    MAX_COMPUTE_SAMPLES = 1 << 18

    def __init__(self, capacity: int, pending: int = PENDING, seed: int = 0) -> None:
        self.pending = int(pending)
        self.ref: collections.OrderedDict[int, tuple[float, float]] = collections.OrderedDict()
        self.meas: collections.OrderedDict[int, tuple[float, float]] = \
            collections.OrderedDict()
        self.sq_err = [0.0, 0.0]
        self.paired = 0
        self.n_reference = 0
        self.peaks = {key: [0.0, 0.0] for key in ("peak_feedforward_nm", "peak_command_nm",
                                                   "peak_pinion_nm")}
        self.n_outputs = 0
        self.assist_sum = 0.0  # dynamics/output's assist flag (column 12), summed
        import numpy as np  # here: a bad params file is refused before numpy is imported

        self.compute_us = np.full(  # touched now, not later
            max(min(int(capacity), self.MAX_COMPUTE_SAMPLES), 1), np.nan)
        self._reservoir = random.Random(seed)
        self.min_dbm = math.inf
        self.n_dbm = 0  # DBM messages seen (the drain's end mark)
        self.states: list[str] = []
        self.state_changes = 0

    def _pair(self, stamp_ns: int, q, mine, other, ref_first: bool) -> None:
        partner = other.pop(stamp_ns, None)
        if partner is None:
            mine[stamp_ns] = (float(q[0]), float(q[1]))
            if len(mine) > self.pending:
                mine.popitem(last=False)
            return
        ref, meas = (partner, q) if not ref_first else (q, partner)
        for i in (0, 1):
            self.sq_err[i] += (float(meas[i]) - float(ref[i])) ** 2
        self.paired += 1

    def command(self, stamp_ns: int, q) -> None:
        """A ``knee/command``: the reference knee angles (rad) of tick ``stamp_ns``."""
        self._pair(stamp_ns, q, self.ref, self.meas, ref_first=True)

    def joint_state(self, stamp_ns: int, q) -> None:
        """A ``joint_states``: the measured knee angles (rad), stamped with their tick."""
        self._pair(stamp_ns, q, self.meas, self.ref, ref_first=False)

    def output(self, row) -> None:
        """A ``dynamics/output`` row (OUTPUT_LABELS of the dynamics node)."""
        for key, col in (("peak_feedforward_nm", 1), ("peak_command_nm", 3),
                         ("peak_pinion_nm", 5)):
            peak = self.peaks[key]
            for i in (0, 1):
                peak[i] = max(peak[i], abs(float(row[col + i])))
        k, size = self.n_outputs, len(self.compute_us)
        if k < size:
            self.compute_us[k] = float(row[11])
        else:  # algorithm R: sample k replaces a kept one with probability size / (k + 1)
            j = self._reservoir.randrange(k + 1)
            if j < size:
                self.compute_us[j] = float(row[11])
        if len(row) > 12:
            self.assist_sum += float(row[12])
        self.n_outputs += 1

    def dbm(self, value_m: float) -> None:
        self.min_dbm = min(self.min_dbm, float(value_m))
        self.n_dbm += 1

    def state(self, text: str) -> bool:
        """A ``safety/state``; True when it differs from the last one."""
        if self.states and self.states[-1] == text:
            return False
        self.state_changes += 1
        if len(self.states) < self.MAX_STATES:
            self.states.append(text)
        else:
            self.states[-1] = text
        return True

    def summary(self, expected_ticks: int) -> dict:
        import numpy as np

        n = self.paired
        have = self.n_outputs > 0
        times = self.compute_us[:min(self.n_outputs, len(self.compute_us))]
        return {
            "reference_ticks": self.n_reference,
            "expected_ticks": expected_ticks,
            "paired_samples": n,
            "tracking_rms_deg": [math.degrees(math.sqrt(e / n)) for e in self.sq_err]
            if n else [float("nan")] * 2,
            **{key: list(peak) if have else [] for key, peak in self.peaks.items()},
            "compute_us_p50_p99": np.percentile(times, [50, 99]).tolist() if have else [],
            "min_dbm_mm": 1e3 * self.min_dbm if math.isfinite(self.min_dbm)
            else float("nan"),
            "safety_states": list(self.states),
            "assist_share": self.assist_sum / self.n_outputs if have else float("nan"),
        }


class BlockSums:
    """Column sums of a stream of rows, kept over consecutive blocks in space fixed at
    construction, so that the sums over any tail of the stream (:meth:`tail`) can be had
    when its length is known only at its end ("all but the first quarter of the run").

    ``max_blocks`` blocks of :attr:`size` rows each; :attr:`size` is 1 at first (every row its
    own block, the sums exact). When every block is full, neighbours merge and the size
    doubles, so ``size <= 2 n / max_blocks`` after ``n`` rows: ``width * max_blocks`` floats
    whatever the stream's length (512 KiB for 4 columns and the default 2**14 blocks).

    Parameters
    ----------
    width : int
        Columns of a row.
    max_blocks : int
        Blocks kept, even, >= 2.
    """

    def __init__(self, width: int, max_blocks: int = 1 << 14) -> None:
        import numpy as np

        if max_blocks < 2 or max_blocks % 2:
            raise ValueError(f"max_blocks must be even and >= 2, got {max_blocks}")
        self.sums = np.full((int(max_blocks), int(width)), 0.0)  # touched now, not later
        self.size = 1
        self.full = 0  # closed blocks in self.sums
        self.n = 0
        self._open = [0.0] * int(width)  # the block being filled, and its rows
        self._open_n = 0

    def add(self, row) -> None:
        """One row of ``width`` floats."""
        acc = self._open
        for i, v in enumerate(row):
            acc[i] += v
        self._open_n += 1
        self.n += 1
        if self._open_n < self.size:
            return
        self.sums[self.full] = acc
        self.full += 1
        self._open, self._open_n = [0.0] * len(acc), 0
        if self.full == len(self.sums):
            half = self.full // 2
            self.sums[:half] = self.sums[0::2] + self.sums[1::2]
            self.sums[half:] = 0.0
            self.full, self.size = half, 2 * self.size

    def tail(self, k: int):
        """The column sums of rows ``k .. n-1`` ((width,) array).

        Exact when ``k`` falls on a block's edge (always while ``n < max_blocks``). Otherwise
        the block holding row ``k`` counts in proportion to its rows from ``k`` on (linear
        within the block), which is off from the exact sum by at most :attr:`size` times the
        range (largest less smallest value) of that column within the block.
        """
        import numpy as np

        if not 0 <= k <= self.n:
            raise ValueError(f"tail start {k} outside [0, {self.n}]")
        acc = np.array(self._open)
        b, r = divmod(k, self.size)
        if b >= self.full:  # in the open block
            r = k - self.full * self.size
            return acc * ((self._open_n - r) / self._open_n) if self._open_n else acc
        return (self.sums[b + 1:self.full].sum(axis=0)
                + self.sums[b] * ((self.size - r) / self.size) + acc)


class PhaseErrorStats:
    """The estimated gait phase against the wearer's truth, % of a cycle, taken a message at a
    time in bounded memory (the figures of :func:`phase_errors`).

    Each gait estimate is paired with the wearer's truth of the same stamp (the driver steps
    the wearer to each reference's stamp and publishes its true phase with it; the estimate of
    that tick carries the same stamp), whichever comes first: at most ``pending`` of each wait
    for their partner (oldest dropped, as a message whose partner was lost: after a trip the
    estimates go on, for instance, while the truths stop). A pair updates:

    - for the RMS over all but the first quarter of the run, over its last quarter, the
      confident share and the cadence followed, whose first pair is known only at the end:
      :class:`BlockSums` of (error^2, confident, estimated cadence, true cadence), exact up
      to ``max_blocks`` pairs (the default 2**14: 33 s at 500 Hz, 164 s at 100 Hz), then off
      by at most one block of ``2 n / max_blocks`` pairs' spread at each quarter's edge;
    - with a change of cadence at ``cadence_change_t_s`` (the wearer's time), sums, counts
      and the peak before and after it, and the true phase of the first pair after it and of
      the last one over :data:`RECONVERGED_PCT` (the earliest and latest by stamp).

    Parameters
    ----------
    cadence_change_t_s : float, optional
        The wearer's time (s) of the cadence schedule's first change; settable until the
        first pair.
    pending : int
        Unpaired estimates (and truths) kept waiting for their partner.
    max_blocks : int
        :class:`BlockSums` blocks.
    """

    def __init__(self, cadence_change_t_s: float | None = None, pending: int = PENDING,
                 max_blocks: int = 1 << 14) -> None:
        self.pending = int(pending)
        self._change_t_s = cadence_change_t_s
        self.est: collections.OrderedDict[int, tuple] = collections.OrderedDict()
        self.tru: collections.OrderedDict[int, tuple] = collections.OrderedDict()
        self.quarters = BlockSums(4, max_blocks)  # err^2, confident, cadence, true cadence
        self.n_before = self.n_after = self.confident_after = 0
        self.sq_before_pct2 = self.sq_after_pct2 = self.max_after_pct = 0.0
        self.first_after: tuple[int, float] | None = None  # (stamp ns, true phase)
        self.last_bad: tuple[int, float] | None = None

    @property
    def cadence_change_t_s(self) -> float | None:
        return self._change_t_s

    @cadence_change_t_s.setter
    def cadence_change_t_s(self, value: float | None) -> None:
        if self.quarters.n and value != self._change_t_s:
            raise ValueError("cadence_change_t_s set after the first phase pair was counted")
        self._change_t_s = value

    @property
    def n(self) -> int:
        """Pairs counted."""
        return self.quarters.n

    def estimate(self, stamp_ns: int, phase: float, confidence: float,
                 cadence_hz: float) -> None:
        """A ``gait/estimate``: phase (cycles), confidence (0..1), cadence (strides/s)."""
        true = self.tru.pop(stamp_ns, None)
        if true is None:
            self._wait(self.est, stamp_ns, (float(phase), float(confidence), float(cadence_hz)))
        else:
            self._count(stamp_ns, float(phase), float(confidence), float(cadence_hz), *true)

    def truth(self, stamp_ns: int, t_s: float, phase: float, cadence_hz: float) -> None:
        """A ``wearer/truth``: the wearer's time (s), phase (cycles) and cadence (strides/s)."""
        est = self.est.pop(stamp_ns, None)
        if est is None:
            self._wait(self.tru, stamp_ns, (float(t_s), float(phase), float(cadence_hz)))
        else:
            self._count(stamp_ns, *est, float(t_s), float(phase), float(cadence_hz))

    def _wait(self, store, stamp_ns, values) -> None:
        store[stamp_ns] = values
        if len(store) > self.pending:
            store.popitem(last=False)

    def _count(self, stamp_ns, phase, confidence, cadence, t_s, true_phase,
               true_cadence) -> None:
        err = ((phase - true_phase) + 0.5) % 1.0 - 0.5  # wrapped into [-0.5, 0.5) cycles
        confident = confidence >= 0.5
        self.quarters.add((err * err, 1.0 if confident else 0.0, cadence, true_cadence))
        tc = self._change_t_s
        if tc is None:
            return
        pct = 100 * abs(err)
        if t_s < tc:
            self.n_before += 1
            self.sq_before_pct2 += pct * pct
        elif t_s >= tc:
            self.n_after += 1
            self.sq_after_pct2 += pct * pct
            self.max_after_pct = max(self.max_after_pct, pct)
            self.confident_after += confident
            if self.first_after is None or stamp_ns < self.first_after[0]:
                self.first_after = (stamp_ns, true_phase)
            if pct >= RECONVERGED_PCT and (self.last_bad is None
                                           or stamp_ns > self.last_bad[0]):
                self.last_bad = (stamp_ns, true_phase)

    def result(self) -> dict:
        """The figures (keys as :func:`phase_errors`); empty when fewer than 8 pairs."""
        n = self.quarters.n
        if n < 8:
            return {}
        k1, k3 = n // 4, 3 * n // 4
        rest, last = self.quarters.tail(k1) / (n - k1), self.quarters.tail(k3) / (n - k3)
        out = {"phase_rms_pct": 100 * math.sqrt(rest[0]),
               "phase_rms_last_quarter_pct": 100 * math.sqrt(last[0]),
               "confident_share": float(rest[1]),
               "cadence_last_quarter_spm": [60 * float(last[2]), 60 * float(last[3])]}
        tc = self._change_t_s
        if tc is not None and self.n_before >= 8 and self.n_after >= 8:
            out.update({
                "cadence_change_t_s": float(tc),
                "phase_rms_before_change_pct": math.sqrt(self.sq_before_pct2 / self.n_before),
                "phase_rms_after_change_pct": math.sqrt(self.sq_after_pct2 / self.n_after),
                "phase_max_after_change_pct": self.max_after_pct,
                "reconverge_strides": 0.0 if self.last_bad is None
                else self.last_bad[1] - self.first_after[1],
                "confident_share_after_change": self.confident_after / self.n_after,
            })
        return out


def phase_errors(estimates, truth, cadence_change_t_s: float | None = None) -> dict:
    """Estimated against true phase, % of a cycle (estimator and wearer modes), of whole
    sequences: :class:`PhaseErrorStats` fed each estimate in order, after the truth of its
    stamp if there is one (every block a single pair: exact).

    ``estimates``: (stamp ns, phase, confidence, cadence strides/s) of each gait estimate;
    ``truth``: stamp ns -> the wearer's (time s, true phase, true cadence strides/s) then.
    RMS over all but the first quarter of the pairs, and over their last quarter. With a
    change of cadence in the wearer's schedule (``cadence_change_t_s``, the wearer's time):
    the RMS before and after it, the largest error after it, the re-convergence (the wearer's
    strides from the change until the error stays under :data:`RECONVERGED_PCT`, 0 when it
    never exceeds it), the confident share after it; and the cadence followed (estimated
    against true, strides/min, mean over the last quarter). Empty when fewer than 8 ticks
    have both.
    """
    estimates = list(estimates)
    stats = PhaseErrorStats(cadence_change_t_s, pending=1,
                            max_blocks=2 * (len(estimates) // 2 + 1))  # > the pairs
    for est in estimates:
        if est[0] in truth:
            stats.truth(est[0], *truth[est[0]])
            stats.estimate(*est)
    return stats.result()
