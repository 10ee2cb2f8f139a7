"""bringup's run summary in bounded memory (issue 15 item 11) gives the figures the old
store-everything summary gave: compared on a synthetic run with the batch computation
(every sample kept, stamps intersected, numpy over the whole arrays), including joint states
that arrive before their command, lost samples on either side, and a repeated state."""

import math

import numpy as np
import pytest

from orthosis_ros.control.run_summary import RunSummary


def _batch(refs, meas, outputs, dbm, states, expected):
    keys = sorted(set(refs) & set(meas))
    err = np.array([np.subtract(meas[k], refs[k]) for k in keys])
    out = np.array(outputs)
    changes = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
    return {
        "reference_ticks": expected, "expected_ticks": expected, "paired_samples": len(keys),
        "tracking_rms_deg": np.degrees(np.sqrt(np.mean(err**2, axis=0))).tolist(),
        "peak_feedforward_nm": np.abs(out[:, 1:3]).max(axis=0).tolist(),
        "peak_command_nm": np.abs(out[:, 3:5]).max(axis=0).tolist(),
        "peak_pinion_nm": np.abs(out[:, 5:7]).max(axis=0).tolist(),
        "compute_us_p50_p99": np.percentile(out[:, 11], [50, 99]).tolist(),
        "min_dbm_mm": 1e3 * min(dbm), "safety_states": changes,
        "assist_share": float(np.mean(out[:, 12])),  # dynamics/output's assist flag column
    }


def test_streamed_summary_equals_the_batch_one():
    rng = np.random.default_rng(3)
    n = 5000
    stamps = [1_000_000_000 + 2_000_000 * k for k in range(n)]
    refs = {s: tuple(rng.normal(0.5, 0.3, 2)) for s in stamps if rng.random() > 0.01}
    meas = {s: tuple(np.add(refs.get(s, (0.0, 0.0)), rng.normal(0, 0.01, 2)))
            for s in stamps if rng.random() > 0.01}
    outputs = [rng.normal(0, 50, 13) for _ in range(n)]
    for row in outputs:
        row[11] = abs(row[11])
    dbm = list(rng.normal(0.04, 0.01, n))
    states = ["OK:"] * 10 + ["WARN:dbm_warn"] * 3 + ["OK:"] * 5 + ["STOP_ASSIST:x"]
    s = RunSummary(capacity=n + 1)
    events = [(k, "ref", st) for k, st in enumerate(stamps) if st in refs]
    # joint states up to 3 ticks early or late against their command
    events += [(k + rng.integers(-3, 4) + 0.5, "meas", st) for k, st in enumerate(stamps)
               if st in meas]
    for _, kind, st in sorted(events):
        (s.command if kind == "ref" else s.joint_state)(st, refs[st] if kind == "ref"
                                                         else meas[st])
    for row in outputs:
        s.output(row)
    for v in dbm:
        s.dbm(v)
    for x in states:
        s.state(x)
    s.n_reference = n
    got, want = s.summary(n), _batch(refs, meas, outputs, dbm, states, n)
    assert got.keys() == want.keys()
    for key in want:
        if isinstance(want[key], list) and want[key] and isinstance(want[key][0], float):
            np.testing.assert_allclose(got[key], want[key], rtol=1e-12, err_msg=key)
        elif isinstance(want[key], float):
            assert got[key] == pytest.approx(want[key], rel=1e-12), key
        else:
            assert got[key] == want[key], key


def test_memory_is_bounded_whatever_the_run_length():
    s = RunSummary(capacity=100, pending=50)
    for k in range(10_000):  # every command's joint state lost
        s.command(k, (0.1, 0.2))
        s.output(np.arange(13.0))
        s.state("OK:" if k % 2 else "WARN:x")
    assert len(s.ref) == 50 and len(s.meas) == 0 and s.paired == 0
    assert len(s.compute_us) == 100
    assert len(s.states) == RunSummary.MAX_STATES and s.state_changes == 10_000
    assert s.states[-1] == "OK:"  # the newest state is kept
    assert math.isnan(s.summary(10_000)["tracking_rms_deg"][0])


def _phase_run(err_of_k, confidence_of_k=lambda k: 1.0, n=400, cadence=0.25):
    """A synthetic run: tick k at 10 ms, the wearer at phase 0.25 k * 0.01 (0.25 strides/s),
    the estimate that plus err_of_k(k), its cadence 0.26 strides/s."""
    truth, estimates = {}, []
    for k in range(n):
        stamp = 1_000_000_000 + 10_000_000 * k
        t = 0.01 * k
        true = (cadence * t) % 1.0
        truth[stamp] = (t, true, cadence)
        estimates.append((stamp, (true + err_of_k(k)) % 1.0, confidence_of_k(k), 0.26))
    return estimates, truth


def test_phase_errors_against_a_hand_calculation():
    from orthosis_ros.control.run_summary import phase_errors

    # 1 % of a cycle off, 5 % for 40 ticks after the change at 2 s, 10 unconfident ticks
    estimates, truth = _phase_run(lambda k: 0.05 if 200 <= k < 240 else 0.01,
                                  lambda k: 0.3 if 150 <= k < 160 else 1.0)
    got = phase_errors(estimates + [(7, 0.9, 1.0, 0.2)], truth, 2.0)  # stamp 7: no truth
    # by hand: over k >= 100, 260 errors of 1 % and 40 of 5 %; last quarter all 1 %; before
    # the change 1 %; after it 40 of 5 % and 160 of 1 %; the last 5 % tick is k = 239, whose
    # true phase is 0.25 * 2.39 = 0.5975 against 0.5 at the change
    want = {"phase_rms_pct": math.sqrt((260 * 1 + 40 * 25) / 300),
            "phase_rms_last_quarter_pct": 1.0,
            "confident_share": 290 / 300,
            "cadence_last_quarter_spm": [60 * 0.26, 60 * 0.25],
            "cadence_change_t_s": 2.0,
            "phase_rms_before_change_pct": 1.0,
            "phase_rms_after_change_pct": math.sqrt((40 * 25 + 160 * 1) / 200),
            "phase_max_after_change_pct": 5.0,
            "reconverge_strides": 0.5975 - 0.5,
            "confident_share_after_change": 1.0}
    assert got.keys() == want.keys()
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-9, atol=1e-12, err_msg=key)


def test_phase_errors_wrap_around_the_cycle_and_need_8_ticks():
    from orthosis_ros.control.run_summary import phase_errors

    # the wearer passes phase 1 -> 0 at 4 s; an estimate 2 % behind is 2 % off, not 98 %
    estimates, truth = _phase_run(lambda k: -0.02, n=800)
    got = phase_errors(estimates, truth)
    assert got["phase_rms_pct"] == pytest.approx(2.0, rel=1e-9)
    assert "cadence_change_t_s" not in got  # no change given
    assert phase_errors(estimates[:7], truth, 2.0) == {}
