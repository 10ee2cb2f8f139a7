"""The figures of one control run, computed as its samples come, in bounded memory: knee
tracking error, peak torques, dynamics compute time, minimum DBM, assist share, the safety
states (:class:`RunSummary`), and the estimated gait phase against the wearer's truth
(:func:`phase_errors`).

ROS-free, as the rest of ``control``: ``orthosis bringup``'s recorder node
(:class:`orthosis_ros.nodes.summary_recorder.SummaryRecorder`) feeds it plain numbers and
arrays. numpy is imported inside the functions (bringup refuses a bad params file before
numpy is imported).
"""

from __future__ import annotations

import collections
import math

__all__ = ["RunSummary", "phase_errors", "RECONVERGED_PCT"]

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
      ``pending`` of each (oldest dropped: a sample whose partner was lost);
    - the dynamics compute times, for their percentiles, in a ring of ``capacity`` floats
      filled at construction (the newest ``capacity`` samples count);
    - the safety states as changes, at most :attr:`MAX_STATES` (then counted only).
    """

    MAX_STATES = 1000

    def __init__(self, capacity: int, pending: int = 4096) -> None:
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

        self.compute_us = np.full(max(int(capacity), 1), np.nan)  # touched now, not later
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
        self.compute_us[self.n_outputs % len(self.compute_us)] = float(row[11])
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


def phase_errors(estimates, truth, cadence_change_t_s: float | None = None) -> dict:
    """Estimated against true phase, % of a cycle (estimator and wearer modes).

    ``estimates``: (stamp ns, phase, confidence, cadence strides/s) of each gait estimate;
    ``truth``: stamp ns -> the wearer's (time s, true phase, true cadence strides/s) then.
    The driver steps the wearer to each reference's stamp and publishes their true phase
    with it; the estimate of that tick carries the same stamp. RMS over all but the first
    quarter of the run, and over its last quarter. With a change of cadence in the
    wearer's schedule (``cadence_change_t_s``, the wearer's time): the RMS before and
    after it, the largest error after it, the re-convergence (the wearer's strides from
    the change until the error stays under :data:`RECONVERGED_PCT`, 0 when it never
    exceeds it) and the cadence followed (estimated against true, strides/min, mean over
    the last quarter of the run). Empty when fewer than 8 ticks have both.
    """
    import numpy as np

    pairs = [(p, truth[t][1], c, r, *truth[t][::2])
             for t, p, c, r in estimates if t in truth]
    n = len(pairs)
    if n < 8:
        return {}
    a = np.array(pairs)  # phase, true phase, confidence, cadence, wearer t, true cadence
    err = ((a[:, 0] - a[:, 1]) + 0.5) % 1.0 - 0.5
    out = {"phase_rms_pct": 100 * float(np.sqrt(np.mean(err[n // 4:] ** 2))),
           "phase_rms_last_quarter_pct":
               100 * float(np.sqrt(np.mean(err[3 * n // 4:] ** 2))),
           "confident_share": float(np.mean(a[n // 4:, 2] >= 0.5)),
           "cadence_last_quarter_spm": [60 * float(np.mean(a[3 * n // 4:, 3])),
                                        60 * float(np.mean(a[3 * n // 4:, 5]))]}
    tc = cadence_change_t_s
    if tc is not None:
        before, after = a[:, 4] < tc, a[:, 4] >= tc
        if before.sum() >= 8 and after.sum() >= 8:
            pct = 100 * np.abs(err)
            bad = np.flatnonzero(after & (pct >= RECONVERGED_PCT))
            p0 = float(a[after, 1][0])
            out.update({
                "cadence_change_t_s": float(tc),
                "phase_rms_before_change_pct": float(np.sqrt(np.mean(pct[before] ** 2))),
                "phase_rms_after_change_pct": float(np.sqrt(np.mean(pct[after] ** 2))),
                "phase_max_after_change_pct": float(pct[after].max()),
                "reconverge_strides": 0.0 if bad.size == 0
                else float(a[bad[-1], 1] - p0),
                "confident_share_after_change": float(np.mean(a[after, 2] >= 0.5)),
            })
    return out
