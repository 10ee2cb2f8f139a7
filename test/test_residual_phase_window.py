"""The driver's motion-against-torque model at an uncertain phase (issue 10 item 6): the phase
sensitivity ``control.drive.knee_model`` gives for a wearer anywhere within ``w + 1/2`` ticks
of the tick (``phase_uncertainty_ticks=w``, the estimator's 3 sigma), tabulated at start-up.

References: the rows' own reading (``rows(k, q, qd, gamma)``, one state at a time) at the knee
state and torque of the time-scaled gait from the core
(:func:`orthosis_ros.core.time_scaling.knee_torque_core`, ``gait_samples``) at sixteenths of a
tick over the whole window (half of them between the table's own samples, none at a knot); and,
for the batched rows the table is built with, the one-state rows themselves.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthosis_ros.control.drive import PHASE_UNCERTAINTY_MAX_S, knee_model
from orthosis_ros.core.analysis import gait_samples
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import dressed_body, load_device_option
from orthosis_ros.core.fourbar import load_mechanism
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.reference import KNEE_INDEX, reference_table
from orthosis_ros.core.time_scaling import knee_torque_core
from orthosis_ros.sim.plant import KneePlant

# the simulated driver's model on each gait at 100 Hz, as test_residual_time_scale builds it
from test_residual_time_scale import CONFIG, GAITS, model  # noqa: E402,F401  (the fixture)


def test_the_batched_rows_are_the_one_state_rows(model):
    """``knee_rows_many`` (the start-up table's) equals ``knee_rows`` state by state, at every
    5th tick (every load case: single, double, smooth sharing's couple, front-rooted), 40 knee
    states about the table's, at the time scales 0, 1 and 1.3: 1e-9 of the largest torque."""
    body, gait, table, rows = model
    dyn = KneePlant(body, gait, table).knee_dynamics
    K = KNEE_INDEX
    rng = np.random.default_rng(7)
    scale = np.abs(table.knee_torque_nm).max()
    kinds = set()
    for k in range(0, table.t_s.size, 5):
        q = table.q[k, K] + rng.normal(0.0, 0.1, (40, 2))
        qd = table.qd[k, K] + rng.normal(0.0, 0.5, (40, 2))
        kinds.add(dyn._kinds[k])
        for gamma in (0.0, 1.0, 1.3):
            A, c = dyn.knee_rows_many(k, q, qd, time_scale=gamma)
            assert A.shape == (40, 2, 2) and c.shape == (40, 2)
            for i in range(40):
                A1, c1 = dyn.knee_rows(k, q[i], qd[i], time_scale=gamma)
                np.testing.assert_allclose(A[i], A1, rtol=0, atol=1e-9 * scale)
                np.testing.assert_allclose(c[i], c1, rtol=0, atol=1e-9 * scale)
    assert len(kinds) >= 4, kinds


def _dense(body, gait, n, half_ticks, gamma, ticks=None, per_tick: int = 16):
    """The time-scaled gait's knee states and required torque at ``1 / per_tick`` of a tick
    about each of ``ticks`` (all n: None), to ``half_ticks`` either side, from the core:
    offsets (m,) and each (len(ticks), m, 2)."""
    ticks = np.arange(n) if ticks is None else np.asarray(ticks)
    offsets = (np.arange(-round(per_tick * half_ticks), round(per_tick * half_ticks) + 1)
               / per_tick)
    phase = np.mod((ticks[:, None] + offsets[None, :]) / n, 1.0).ravel()
    r = gamma / gait.cycle_time_s
    g = gait_samples(body, gait.with_cycle_time(1.0), phase)
    shape = (ticks.size, offsets.size, 2)
    q = g.q[:, KNEE_INDEX].reshape(shape)
    qd = (g.qd[:, KNEE_INDEX] * r).reshape(shape)
    qdd = (g.qdd[:, KNEE_INDEX] * r * r).reshape(shape)
    tau = knee_torque_core(body, gait, phase, r).reshape(shape)
    return offsets, q, qd, qdd, tau


def _dense_reading(rows, k, gamma, judged, sens, q, qd, qdd, tau):
    """Tick ``k``'s rows read at the wearer's dense states (offsets, 2) against its phase
    allowance ``sens`` (2,) on the judged knees: the largest reading over it (N m) and the
    largest reading's share of it."""
    excess, ratio = -math.inf, 0.0
    for i in range(q.shape[0]):
        A, c = rows(k, q[i], qd[i], gamma)[:2]
        e = np.abs(np.asarray(A) @ qdd[i] + np.asarray(c) - tau[i])
        for s in (0, 1):
            if judged[s]:
                excess = max(excess, e[s] - sens[s])
                ratio = max(ratio, e[s] / max(sens[s], 1e-9))
    return excess, ratio


@pytest.mark.parametrize("w,gamma", [(2.5, 1.0), (2.5, 1.25), (7.0, 1.0)])
def test_the_sensitivity_bounds_the_model_over_the_phase_uncertainty(model, w, gamma):
    """For a wearer exactly on the time-scaled gait at any phase within ``w + 1/2`` ticks of
    the tick's, the model's own residual ``A(k) q'' + c(k; q, q') - tau`` is within the phase
    sensitivity the rows give with ``phase_uncertainty_ticks=w``, on every judged knee of every
    third tick, at sixteenths of a tick, to 1e-6 of the largest torque; not vacuous: the reading
    reaches 60 % of it somewhere, and on the upright gait the window's sensitivity is larger than
    the half tick's (the wearer further off reads more)."""
    body, gait, table, rows = model
    n = table.t_s.size
    K = KNEE_INDEX
    offsets, q, qd, qdd, tau = _dense(body, gait, n, w + 0.5, gamma)
    scale = np.abs(tau).max()
    excess, ratio, judged_ticks, wider = -math.inf, 0.0, 0, 0.0
    for k in range(0, n, 3):
        out = rows(k, table.q[k, K], gamma * table.qd[k, K], gamma, phase_uncertainty_ticks=w)
        judged, sens = out[2], out[4]
        if not any(judged):
            continue
        judged_ticks += 1
        half = rows(k, table.q[k, K], gamma * table.qd[k, K], gamma)[4]
        wider = max(wider, max(s - h for s, h, j in zip(sens, half, judged) if j))
        ex, ra = _dense_reading(rows, k, gamma, judged, sens, q[k], qd[k], qdd[k], tau[k])
        excess, ratio = max(excess, ex), max(ratio, ra)
    assert judged_ticks > n // 6
    assert excess <= 1e-6 * scale, excess
    assert ratio >= 0.6, ratio
    if gait.contact_model == "rollover":
        assert wider > 10.0, wider


def test_the_sensitivity_grows_with_the_window_and_stops_at_the_cap(model):
    """The sensitivity never shrinks as the phase uncertainty grows (a wider window holds the
    narrower), it is the half tick's at ``w`` = 0 and None, and a phase uncertainty over the
    cap (``PHASE_UNCERTAINTY_MAX_S``, 15 ticks at 100 Hz) judges no knee at any tick, while at
    the cap itself a tick far from any change of the judged rows still judges (an infinite
    uncertainty is over it; NaN is none given). A cap that is not finite, negative or over
    half the cycle is refused by name."""
    body, gait, table, rows = model
    n = table.t_s.size
    K = KNEE_INDEX
    cap = PHASE_UNCERTAINTY_MAX_S * table.rate_hz
    assert rows.max_phase_uncertainty_ticks == pytest.approx(cap)
    at_cap = 0
    for k in range(n):
        args = (k, table.q[k, K], table.qd[k, K], 1.1, 0.1)
        prev = None
        base = rows(*args)
        zero = rows(*args, phase_uncertainty_ticks=0.0)
        assert base[4] == zero[4] and base[2] == zero[2]
        for w in (0.0, 0.3, 1.0, 2.5, 4.9, 7.0, cap):
            out = rows(*args, phase_uncertainty_ticks=w)
            if not any(out[2]):
                break  # judges no knee from here on (near a change of the rows)
            if prev is not None:
                assert all(a >= b for a, b in zip(out[4], prev)), (k, w)
            prev = out[4]
            at_cap += w == cap
        for over_cap in (cap + 0.01, math.inf):
            over = rows(*args, phase_uncertainty_ticks=over_cap)
            assert tuple(over[2]) == (False, False) and over[4] == (0.0, 0.0)
        assert rows(*args, phase_uncertainty_ticks=math.nan)[4] == base[4]  # none given
    assert at_cap > n // 10
    for bad in (-0.1, math.nan, math.inf, 5.0):  # 5 s: over half the 8 s cycle
        with pytest.raises(ValueError, match="max_phase_uncertainty_s"):
            knee_model(body, gait, table, phase_sensitivity=True, max_phase_uncertainty_s=bad)


@pytest.mark.parametrize("gait_file", GAITS)
def test_the_sensitivity_bounds_the_model_at_500_hz(gait_file):
    """The same at 500 Hz, where the table samples every half tick (1 ms) and the knots' two
    sides must be sampled further out than the gait's own snapping of a time to a knot (1e-9
    of the cycle): ``w`` = 12.5 ticks (25 ms, the 100 Hz case's 2.5), every 29th tick, the
    reading at eighths of a tick (0.25 ms), to 1e-6 of the largest torque; not vacuous, 60 %.
    (With the knots' sides at 1e-6 tick, inside the snapping, the upright gait's reading was
    3.2 N m over on these ticks.)"""
    mech = load_mechanism(CONFIG / "mechanism_paper.yaml")
    body = dressed_body(load_body(CONFIG / "body.yaml"),
                        load_device_option(CONFIG / "device.yaml"), mech)
    gait = load_gait(CONFIG / gait_file)
    table = reference_table(body, gait, mech, 500.0)
    rows = knee_model(body, gait, table, KneePlant(body, gait, table).knee_dynamics,
                      phase_sensitivity=True)
    n, K, w, gamma = table.t_s.size, KNEE_INDEX, 12.5, 1.0
    ticks = np.arange(0, n, 29)
    offsets, q, qd, qdd, tau = _dense(body, gait, n, w + 0.5, gamma, ticks, per_tick=8)
    scale = np.abs(tau).max()
    excess, ratio, judged_ticks = -math.inf, 0.0, 0
    for a, k in enumerate(ticks.tolist()):
        out = rows(k, table.q[k, K], table.qd[k, K], gamma, phase_uncertainty_ticks=w)
        judged, sens = out[2], out[4]
        if not any(judged):
            continue
        judged_ticks += 1
        ex, ra = _dense_reading(rows, k, gamma, judged, sens, q[a], qd[a], qdd[a], tau[a])
        excess, ratio = max(excess, ex), max(ratio, ra)
    assert judged_ticks > ticks.size // 2
    assert excess <= 1e-6 * scale, excess
    assert ratio >= 0.6, ratio
