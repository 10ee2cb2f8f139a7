"""bringup's summary keeps nothing per message (issue 15 item 11: bringup's process flat within
5 MB over 5 min at 500 Hz): the ROS-free part of its recorder (RunSummary and PhaseErrorStats,
what nodes/summary_recorder.py feeds from each message) is fed N and 10 N synthetic ticks, and

- the memory it retains (tracemalloc) and its element counts are the same for both;
- its figures equal numpy over every message (the independent reference: all arrays kept,
  stamps intersected, the definitions of the summary applied to the whole arrays), exactly
  while the pairs fit the block store and within the bound the block store states beyond.

No timing is asserted.
"""

import gc
import math
import tracemalloc

import numpy as np
import pytest

from orthosis_ros.control.run_summary import (RECONVERGED_PCT, BlockSums, PhaseErrorStats,
                                              RunSummary)

RATE_HZ = 500.0
CHANGE_T_S = 8.0  # bringup's default schedule: 25 % faster after one 8 s stride


def _ticks(n, seed):
    """n ticks of a 500 Hz run with the wearer: the estimate's phase error drifts and jumps
    after the cadence change, 1 % of estimates and 1 % of truths lost (only in the first
    2000 ticks, so that the unpaired count is the same for every n), a tenth unconfident,
    either of a pair first."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    t = k / RATE_HZ
    true_rate = np.where(t < CHANGE_T_S, 0.125, 0.15625)  # strides/s
    true_phase = np.cumsum(true_rate) / RATE_HZ  # cycles, not wrapped
    err = (0.004 * np.sin(2 * np.pi * t / 37.0) + rng.normal(0.0, 0.002, n)
           + np.where((t >= CHANGE_T_S) & (t < CHANGE_T_S + 3.0), 0.05, 0.0))
    return {
        "stamp": 1_000_000_000 + 2_000_000 * k,
        "t": t, "true_phase": true_phase, "true_rate": true_rate,
        "phase": (true_phase + err) % 1.0,  # the estimator's phase is wrapped
        "confidence": np.where(rng.random(n) < 0.1, 0.3, 0.9),
        "rate": true_rate * (1 + rng.normal(0.0, 0.02, n)),
        "est_lost": (k % 97 == 5) & (k < 2000),
        "truth_lost": (k % 89 == 7) & (k < 2000),
        "truth_first": rng.random(n) < 0.5,  # which of the pair arrives first
        "q_ref": rng.normal(0.5, 0.3, (n, 2)),
        "q_err": rng.normal(0.0, 0.01, (n, 2)),
        "out": np.abs(rng.normal(0.0, 50.0, (n, 13))),
        "dbm": rng.normal(0.04, 0.01, n),
    }


def _feed(d, run, phase):
    """Feed the ticks as bringup's recorder does, message by message (floats, as decoded)."""
    stamp, lost_e, lost_t, first = d["stamp"], d["est_lost"], d["truth_lost"], d["truth_first"]
    for k in range(len(stamp)):
        s = int(stamp[k])
        est = (s, float(d["phase"][k]), float(d["confidence"][k]), float(d["rate"][k]))
        tru = (s, float(d["t"][k]), float(d["true_phase"][k]), float(d["true_rate"][k]))
        order = ((phase.truth, tru), (phase.estimate, est)) if first[k] else \
            ((phase.estimate, est), (phase.truth, tru))
        for f, args in order:
            if not ((f == phase.truth and lost_t[k]) or (f == phase.estimate and lost_e[k])):
                f(*args)
        q = d["q_ref"][k]
        run.command(s, q)
        run.joint_state(s, q + d["q_err"][k])
        run.output(d["out"][k])
        run.dbm(float(d["dbm"][k]))
        run.state("OK:" if k % 1000 else "WARN:dbm_warn")
    run.n_reference = len(stamp)


def _retained(n, seed=1):
    d = _ticks(n, seed)
    gc.collect()
    tracemalloc.start()
    try:
        run = RunSummary(capacity=n + 1)
        phase = PhaseErrorStats(CHANGE_T_S)
        gc.collect()
        base = tracemalloc.get_traced_memory()[0]
        _feed(d, run, phase)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    return grown, run, phase, d


def _reference(d):
    """The summary's phase figures by numpy over every message kept (pairs in stamp order)."""
    both = ~d["est_lost"] & ~d["truth_lost"]
    err = ((d["phase"][both] - d["true_phase"][both]) + 0.5) % 1.0 - 0.5
    conf, rate = d["confidence"][both], d["rate"][both]
    true_rate, t, true_phase = d["true_rate"][both], d["t"][both], d["true_phase"][both]
    n = len(err)
    pct = 100 * np.abs(err)
    before, after = t < CHANGE_T_S, t >= CHANGE_T_S
    bad = np.flatnonzero(after & (pct >= RECONVERGED_PCT))
    return {
        "phase_rms_pct": 100 * np.sqrt(np.mean(err[n // 4:] ** 2)),
        "phase_rms_last_quarter_pct": 100 * np.sqrt(np.mean(err[3 * n // 4:] ** 2)),
        "confident_share": np.mean(conf[n // 4:] >= 0.5),
        "cadence_last_quarter_spm": [60 * np.mean(rate[3 * n // 4:]),
                                     60 * np.mean(true_rate[3 * n // 4:])],
        "cadence_change_t_s": CHANGE_T_S,
        "phase_rms_before_change_pct": np.sqrt(np.mean(pct[before] ** 2)),
        "phase_rms_after_change_pct": np.sqrt(np.mean(pct[after] ** 2)),
        "phase_max_after_change_pct": pct[after].max(),
        "reconverge_strides": true_phase[bad[-1]] - true_phase[after][0],
        "confident_share_after_change": np.mean(conf[after] >= 0.5),
    }, {"err2": err ** 2, "conf": (conf >= 0.5).astype(float), "rate": rate,
        "true_rate": true_rate, "n": n}


N = 20_000  # 40 s at 500 Hz: already past the 2**14 pairs the block store holds exactly


@pytest.fixture(scope="module")
def runs():
    return {n: _retained(n) for n in (N, 10 * N)}


def test_retained_memory_and_counts_do_not_grow_with_the_run(runs):
    (small, run_s, ph_s, _), (large, run_l, ph_l, _) = runs[N][:4], runs[10 * N][:4]
    # the stores' sizes: fixed at construction (the compute-time store by its capacity,
    # n + 1 here, capped at RunSummary.MAX_COMPUTE_SAMPLES)
    assert ph_s.quarters.sums.shape == ph_l.quarters.sums.shape == (1 << 14, 4)
    assert ph_l.n > 10 * ph_s.n - 100  # the large run did count ten times the pairs
    assert len(ph_s.est) + len(ph_s.tru) == len(ph_l.est) + len(ph_l.tru) < 100
    assert len(run_s.ref) == len(run_l.ref) == 0 and len(run_s.meas) == len(run_l.meas) == 0
    assert len(run_l.states) == 2 * 200 <= RunSummary.MAX_STATES  # a change every 1000 ticks
    # tracemalloc: what the two classes hold after the feed, less what they held before it.
    # 10 N ticks must not retain more than N ticks do (the states list aside: 360 changes
    # more, ~30 kB; a dict's table and a few floats beside it)
    slack_b = 64 * 1024
    assert large - small < slack_b, (small, large)
    assert large < 256 * 1024, large  # and nothing near the 150 k ticks' old ~50 MB


@pytest.mark.parametrize("n", [5_000, N, 10 * N])
def test_phase_figures_equal_numpy_over_every_message(n, runs):
    if n in runs:
        _, _, phase, d = runs[n]
    else:
        d = _ticks(n, 1)
        phase = PhaseErrorStats(CHANGE_T_S)
        _feed(d, RunSummary(capacity=n + 1), phase)
    got = phase.result()
    want, cols = _reference(d)
    assert got.keys() == want.keys()
    assert phase.n == cols["n"]
    size = phase.quarters.size
    # the block store's bound at a tail's edge: size rows times the column's range, over the
    # rows the figure averages; exact (size 1) while the pairs fit its 2**14 blocks
    m = cols["n"]
    tol = {key: (size * np.ptp(cols[col]) / w if size > 1 else 0.0)
           for key, col, w in (("rest_err2", "err2", m - m // 4),
                               ("last_err2", "err2", m - 3 * m // 4),
                               ("conf", "conf", m - m // 4),
                               ("rate", "rate", m - 3 * m // 4),
                               ("true_rate", "true_rate", m - 3 * m // 4))}
    if n < 1 << 14:
        assert size == 1
    else:
        assert size == 2 ** math.ceil(math.log2(m / (1 << 14)))
    rtol = 1e-11  # summation order (running sums against numpy's pairwise sums)
    mean_sq = lambda rms_pct: (rms_pct / 100) ** 2  # noqa: E731
    for key, tol_key in (("phase_rms_pct", "rest_err2"),
                         ("phase_rms_last_quarter_pct", "last_err2")):
        assert abs(mean_sq(got[key]) - mean_sq(want[key])) <= (
            tol[tol_key] + rtol * mean_sq(want[key])), key
    assert abs(got["confident_share"] - want["confident_share"]) <= tol["conf"] + 1e-12
    for i, tol_key in enumerate(("rate", "true_rate")):
        assert abs(got["cadence_last_quarter_spm"][i] - want["cadence_last_quarter_spm"][i]) \
            <= 60 * tol[tol_key] + rtol * want["cadence_last_quarter_spm"][i]
    # the bound is no licence: at the summary's printed precision the figures are the same
    assert f"{got['phase_rms_pct']:.2f}" == f"{want['phase_rms_pct']:.2f}"
    assert f"{got['phase_rms_last_quarter_pct']:.2f}" == \
        f"{want['phase_rms_last_quarter_pct']:.2f}"
    assert f"{100 * got['confident_share']:.0f}" == f"{100 * want['confident_share']:.0f}"
    assert [f"{x:.2f}" for x in got["cadence_last_quarter_spm"]] == \
        [f"{x:.2f}" for x in want["cadence_last_quarter_spm"]]
    # the figures of the change are streamed sums, counts and extremes: exact but for the
    # summation order
    for key in ("cadence_change_t_s", "phase_rms_before_change_pct",
                "phase_rms_after_change_pct", "phase_max_after_change_pct",
                "reconverge_strides", "confident_share_after_change"):
        np.testing.assert_allclose(got[key], want[key], rtol=rtol, atol=1e-12, err_msg=key)
    assert got["reconverge_strides"] > 0.3  # the 3 s jump after the change is seen


def test_run_figures_equal_numpy_over_every_message(runs):
    _, run, _, d = runs[10 * N]
    s = run.summary(10 * N)
    err = d["q_err"]
    np.testing.assert_allclose(s["tracking_rms_deg"],
                               np.degrees(np.sqrt(np.mean(err ** 2, axis=0))), rtol=1e-9)
    assert s["paired_samples"] == 10 * N
    np.testing.assert_allclose(s["peak_command_nm"], d["out"][:, 3:5].max(axis=0), rtol=0)
    np.testing.assert_allclose(s["compute_us_p50_p99"],
                               np.percentile(d["out"][:, 11], [50, 99]), rtol=0)  # all kept
    assert s["min_dbm_mm"] == pytest.approx(1e3 * d["dbm"].min(), rel=1e-12)
    assert s["assist_share"] == pytest.approx(np.mean(d["out"][:, 12]), rel=1e-9)


def test_compute_times_beyond_the_store_are_a_uniform_sample():
    # a store smaller than the run (a run past RunSummary.MAX_COMPUTE_SAMPLES): the kept
    # samples are a uniform draw of all, not the newest; compute times that rise over the run
    # would give the newest-only ring's p50 near the top
    size, n = 2000, 100_000
    times = np.linspace(100.0, 300.0, n)
    s = RunSummary(capacity=size)
    row = np.zeros(13)
    for v in times:
        row[11] = v
        s.output(row)
    assert len(s.compute_us) == size and not np.isnan(s.compute_us).any()
    p50, p99 = s.summary(n)["compute_us_p50_p99"]
    want = np.percentile(times, [50, 99])
    # sampling error of a quantile from 2000 uniform draws: sd sqrt(p (1 - p) / K) of the
    # rank, times the 200 us spread: 2.2 us at p50, 0.45 us at p99; 5 sd allowed
    assert abs(p50 - want[0]) < 5 * 200 * math.sqrt(0.25 / size)
    assert abs(p99 - want[1]) < 5 * 200 * math.sqrt(0.99 * 0.01 / size)
    # the same seed gives the same figures
    s2 = RunSummary(capacity=size)
    for v in times:
        row[11] = v
        s2.output(row)
    assert s2.summary(n)["compute_us_p50_p99"] == [p50, p99]


def test_the_compute_store_is_capped():
    assert len(RunSummary(capacity=10 ** 8).compute_us) == RunSummary.MAX_COMPUTE_SAMPLES


def test_block_sums_tail_against_numpy_and_its_bound():
    rng = np.random.default_rng(5)
    rows = np.cumsum(rng.normal(0, 1, (10_000, 2)), axis=0)  # a drifting signal
    b = BlockSums(2, max_blocks=64)
    for r in rows:
        b.add(r)
    assert b.size == 256 and b.sums.shape == (64, 2)  # 10 000 rows in at most 64 blocks
    for k in (0, 1, 255, 256, 2500, 7500, 9999, 10_000):
        want = rows[k:].sum(axis=0)
        blk = rows[(k // b.size) * b.size:(k // b.size + 1) * b.size]
        bound = b.size * np.ptp(blk, axis=0) if k % b.size else 0.0
        assert np.all(np.abs(b.tail(k) - want) <= bound + 1e-9 * np.abs(rows).sum()), k
    with pytest.raises(ValueError, match="even"):
        BlockSums(2, max_blocks=3)
    with pytest.raises(ValueError, match="outside"):
        b.tail(10_001)


def test_unpaired_messages_are_bounded():
    ph = PhaseErrorStats(pending=50)
    for k in range(10_000):  # a wearer truth that never comes
        ph.estimate(k, 0.1, 1.0, 0.2)
    assert len(ph.est) == 50 and ph.n == 0 and ph.result() == {}
    ph.truth(9_999, 0.0, 0.1, 0.2)  # the newest still pairs
    assert ph.n == 1 and len(ph.est) == 49


def test_the_change_time_cannot_move_once_pairs_are_counted():
    ph = PhaseErrorStats()
    ph.cadence_change_t_s = 8.0  # before the first pair: fine
    ph.truth(1, 0.0, 0.0, 0.125)
    ph.estimate(1, 0.0, 1.0, 0.125)
    with pytest.raises(ValueError, match="after the first phase pair"):
        ph.cadence_change_t_s = 4.0
