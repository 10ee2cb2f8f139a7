"""The control and simulation paths on a rollover-contact gait (issue 10 item 6).

The reference table, the controller's folded measured-state knee dynamics, the simulated
plant's knee rows and the monitor's measured ZMP/DBM, on ``config/gait_upright.yaml`` (heel
strike, foot flat, heel rise, smooth load sharing) and on the measured treadmill table made to
visit every contact phase (as ``test_dynamics_rollover.rollover_all``: heel only, flat, toe
only, tip only, double). The independent reference is Pinocchio's RNEA on the whole-body tree
on a planar base at the root toe tip driven with the reference toe motion (the measured knees
move the body above the stance foot; the foot's contact with the floor keeps its reference
motion), with the front foot's reaction as an external force in smooth double support
(``test_dynamics_rollover.front_load_rnea``); the plant's fast path is held against its own
core path, which takes the rows from three evaluations of the vectorised core.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from orthosis_ros.control.gait_clock import GaitClock
from orthosis_ros.control.safety import MeasuredBalance, measured_balance
from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.analysis import analyze_gait, gait_samples
from orthosis_ros.core.body import SEGMENTS, load_body
from orthosis_ros.core.device import body_with_device, device_parts, load_device
from orthosis_ros.core.dynamics import inverse_dynamics
from orthosis_ros.core.gait import CONTACT_PHASES, EVENTS, load_gait
from orthosis_ros.core.gait_import import _read_csv, gait_from_table
from orthosis_ros.core.kinematics import JOINTS, forward_kinematics
from orthosis_ros.core.knee_dynamics import MeasuredKneeDynamics, core_knee_torque
from orthosis_ros.core.reference import KNEE_INDEX, reference_table
from orthosis_ros.sim.plant import KneePlant, knee_rows_rolling
from test_dynamics_pinocchio import base_wrench_world, build_pin_chain, planar_base_state
from test_dynamics_rollover import front_load_rnea, root_state

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
BODY = load_body(CONFIG / "body.yaml")
MECH = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
UPRIGHT = load_gait(CONFIG / "gait_upright.yaml")
TABLE = ROOT / "test" / "data" / "walking_trial_2d_gait_table.csv"
DRESSED = body_with_device(BODY, list(device_parts(load_device(CONFIG / "device.yaml"), BODY,
                                                   MECH)))


def every_phase_gait():
    """The measured table, made to visit every contact phase of the root foot (see
    test_dynamics_rollover.rollover_all, the same construction)."""
    data = _read_csv(TABLE)
    smp = data["samples"]
    pct = np.asarray(smp["percent"])
    pitch = -np.asarray(smp["pelvis_tilt_deg"]) + np.asarray(smp["hip_flexion_deg"]) - \
        np.asarray(smp["knee_flexion_deg"]) + np.asarray(smp["ankle_dorsiflexion_deg"])
    data["ankle_offset_deg"] = float(pitch[(pct >= 6.0) & (pct <= 28.0)].mean())
    pitch = pitch - data["ankle_offset_deg"]
    smp["mtp_extension_deg"] = list(0.6 * np.maximum(0.0, -pitch - 3.0))
    data.pop("events_percent", None)
    data["stance_percent"] = 56.0
    gait, _ = gait_from_table(data, where="variant")
    return gait


CASES = {"upright": (UPRIGHT, 200), "every_phase": (every_phase_gait(), 400)}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    gait, n = CASES[request.param]
    t = np.arange(n) * gait.cycle_time_s / n
    return request.param, gait, gait_samples(BODY, gait, t)


def measured(g, k, rng):
    """The reference row k with both knees' angle and rate moved (a measured state)."""
    q, qd = g.q[k].copy(), g.qd[k].copy()
    q[KNEE_INDEX] += rng.normal(0.0, 0.05, 2)
    qd[KNEE_INDEX] += rng.normal(0.0, 0.3, 2)
    return q, qd


def pin_knees(body, g, k, q, qd):
    """Pinocchio's knee torques (2,) at state (q, qd) with the root toe's reference motion."""
    one = dataclasses.replace(_row(g, k), q=q[None], qd=qd[None])
    kin = forward_kinematics(body, one.q, one.qd, one.qdd, one.stance_right, one.root,
                             base=one.base)
    a = SimpleNamespace(samples=one, kinematics=kin)
    if not bool(g.double_support[k]):
        side = "right" if g.stance_right[k] else "left"
        pc = build_pin_chain(body, side, base="planar")
        bq, bv, ba = planar_base_state(*root_state(a, 0))
        tau = pin.rnea(pc.model, pc.model.createData(), pc.q_pin(q, bq), pc.v_pin(qd, bv),
                       pc.v_pin(g.qdd[k], ba))
        return pc.to_anatomical(tau)[KNEE_INDEX]
    # smooth double support: the front foot's reaction at the core's centre of pressure (its
    # position is the load model's choice; the rest is Pinocchio's)
    dyn = inverse_dynamics(body, kin, one.stance_right, np.ones(1, dtype=bool),
                           rear_share=one.rear_share, foot_patches_x_m=one.foot_patches_x_m)
    tau, *_ = front_load_rnea(body, a, 0, dyn.cop_x_m[0])
    return tau[KNEE_INDEX]


@pytest.mark.parametrize("body", [BODY, DRESSED], ids=["bare", "with_device"])
def test_measured_knee_dynamics_match_rnea_in_every_contact_phase(case, body):
    """The controller's folded knee equations (MeasuredKneeDynamics) and the one-sample core
    (core_knee_torque) at measured knee states, against Pinocchio, 1e-9 of the largest knee
    torque, in every contact phase the gait has; at the reference state they are the table's."""
    name, gait, g = case
    phases = set(g.contact)
    want = {"flat_foot", "double"} | ({"heel_only", "toe_only", "tip_only"}
                                      if name == "every_phase" else set())
    assert want <= phases, phases
    assert g.base is not None and np.abs(g.base.vel).max() > 0  # the root toe tip moves
    dyn = MeasuredKneeDynamics(body, g)
    rng = np.random.default_rng(7)
    rows = [int(k) for ph in sorted(phases)
            for k in np.flatnonzero(g.contact == ph)[::max(1, (g.contact == ph).sum() // 6)]]
    scale = 0.0
    got, ref, core = [], [], []
    for k in rows:
        q, qd = measured(g, k, rng)
        got.append(dyn.knee_torque(k, q[KNEE_INDEX], qd[KNEE_INDEX]))
        ref.append(pin_knees(body, g, k, q, qd))
        if name == "upright":
            core.append(core_knee_torque(body, gait, float(g.t[k]), q[KNEE_INDEX],
                                         qd[KNEE_INDEX])[3])
    got, ref = np.array(got), np.array(ref)
    scale = np.abs(ref).max()
    assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * scale)
    if core:
        assert_allclose(np.array(core), ref, rtol=1e-9, atol=1e-9 * scale)
    a = analyze_gait(body, gait, t=g.t)
    at_ref = np.array([dyn.knee_torque(k, g.q[k, KNEE_INDEX], g.qd[k, KNEE_INDEX])
                       for k in range(g.t.size)])
    assert_allclose(at_ref, a.torque_nm[:, KNEE_INDEX], rtol=0, atol=1e-9 * scale)


def test_reference_table_of_the_upright_gait_is_the_analysis():
    """reference_table (controller and driver) on the rollover gait: knee torque, ratio and
    pinion speed equal analyze_gait's at the tick times; the toe motion is carried."""
    tb = reference_table(BODY, UPRIGHT, MECH, 25.0)
    a = analyze_gait(BODY, UPRIGHT, MECH, t=tb.t_s)
    scale = np.abs(a.torque_nm[:, KNEE_INDEX]).max()
    assert_allclose(tb.knee_torque_nm, a.torque_nm[:, KNEE_INDEX], rtol=0, atol=1e-9 * scale)
    for i, side in enumerate(("right", "left")):
        m = a.knees[side].mechanism
        assert_allclose(tb.dknee_dpinion[:, i], m.dknee_dpinion, rtol=1e-12, atol=0)
        assert_allclose(tb.pinion_speed_rad_s[:, i], m.pinion_speed_rad_s, rtol=1e-12, atol=0)
    assert tb.base is not None and tb.root is not None and tb.foot_patches_x_m is not None
    assert tb.valid.all()


@pytest.mark.parametrize("which", ["single", "double_rear", "double_front"])
def test_plant_fast_step_equals_core_step_on_rollover(which):
    """The plant's tick path (folded rows) and core path (three core evaluations) from the
    same measured state agree to 1e-9 rad/s^2; in double support the solved knee is the loaded
    foot's (rear while it carries half or more, then the front's)."""
    tb = reference_table(BODY, UPRIGHT, MECH, 100.0)
    plant = KneePlant(BODY, UPRIGHT, tb)
    share = tb.rear_share
    if which == "single":
        k = int(np.flatnonzero(~tb.double_support)[120])
    elif which == "double_rear":
        k = int(np.flatnonzero(tb.double_support & (share > 0.6))[5])
    else:
        k = int(np.flatnonzero(tb.double_support & (share < 0.4))[5])
    assert plant._rows_dyn.front_rooted[k] == (which == "double_front")
    dev = tb.knee_torque_nm[k] + np.random.default_rng(3).normal(0.0, 2.0, 2)
    outs = []
    for path in ("tick", "core"):
        p = KneePlant(BODY, UPRIGHT, tb)
        p.q = tb.q[k, KNEE_INDEX] + np.array([0.02, -0.015])
        p.qd = tb.qd[k, KNEE_INDEX] + np.array([0.1, 0.05])
        acc = (p.step_tick(k, 0.01, dev) if path == "tick"
               else p.step_core(float(tb.t_s[k]), 0.01, dev))
        outs.append((acc, p.q.copy(), p.qd.copy()))
    for a, b in zip(outs[0], outs[1]):
        assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_plant_reproduces_the_reference_under_the_required_torque():
    """Driven by the table's required torque, the plant's knees follow the rollover gait over
    a cycle: the solved knee's row gives the reference acceleration at the reference state
    (hand check of A q''_ref + c = tau_req), and the knees stay within 1 deg."""
    tb = reference_table(BODY, UPRIGHT, MECH, 100.0)
    g = gait_samples(BODY, UPRIGHT, tb.t_s)
    for k in range(0, tb.t_s.size, 37):
        A, c, solved = knee_rows_rolling(BODY, _row(g, k), g.q[k], g.qd[k])
        lhs = A @ g.qdd[k, KNEE_INDEX] + c
        assert_allclose(lhs[solved], tb.knee_torque_nm[k][solved], rtol=1e-9, atol=1e-7)
    p = KneePlant(BODY, UPRIGHT, tb)
    worst = 0.0
    for k in range(tb.t_s.size):
        p.step_tick(k, 0.01, tb.knee_torque_nm[k])
        worst = max(worst, float(np.abs(p.q - tb.q[(k + 1) % tb.t_s.size, KNEE_INDEX]).max()))
    assert worst < np.deg2rad(1.0)


def _row(g, k):
    """Row k of gait samples ``g`` as one-sample GaitSamples."""
    sl = slice(k, k + 1)
    out = {}
    for f in dataclasses.fields(g):
        v = getattr(g, f.name)
        if isinstance(v, np.ndarray):
            out[f.name] = v[sl]
        elif v is None:
            out[f.name] = None
        else:  # BaseMotion
            out[f.name] = type(v)(*(np.asarray(x)[sl] for x in dataclasses.astuple(v)))
    return type(g)(**out)


def test_measured_balance_on_rollover_matches_rnea_zmp():
    """The monitor's measured ZMP/DBM on the rollover gait: the tick path equals the core path
    at measured knees (1e-9 m), and in single support the ZMP is Pinocchio's ground wrench's
    centre of pressure (moment about the origin over the vertical force); at the reference
    knees the DBM is analyze_gait's."""
    rate = 25.0
    mb = MeasuredBalance(BODY, UPRIGHT, rate)
    g = gait_samples(BODY, UPRIGHT, np.arange(200) / rate)
    a = analyze_gait(BODY, UPRIGHT, t=g.t)
    rng = np.random.default_rng(5)
    for k in range(0, 200, 7):
        q, qd = measured(g, k, rng)
        z, dbm = mb.at_tick(k, q[KNEE_INDEX], qd[KNEE_INDEX])
        zc, dbmc = measured_balance(BODY, UPRIGHT, float(g.t[k]), q[KNEE_INDEX], qd[KNEE_INDEX])
        assert z == pytest.approx(zc, abs=1e-9) and dbm == pytest.approx(dbmc, abs=1e-9)
        if not g.double_support[k]:
            side = "right" if g.stance_right[k] else "left"
            pc = build_pin_chain(BODY, side, base="planar")
            one = _row(g, k)
            one = dataclasses.replace(one, q=q[None], qd=qd[None])
            kin = forward_kinematics(BODY, one.q, one.qd, one.qdd, one.stance_right, one.root,
                                     base=one.base)
            st = root_state(SimpleNamespace(samples=one, kinematics=kin), 0)
            bq, bv, ba = planar_base_state(*st)
            tau = pin.rnea(pc.model, pc.model.createData(), pc.q_pin(q, bq), pc.v_pin(qd, bv),
                           pc.v_pin(g.qdd[k], ba))
            f, m_o = base_wrench_world(tau[:3], st[3], st[0])
            assert z == pytest.approx(m_o / f[1], abs=1e-9)
        z0, dbm0 = mb.at_tick(k, g.q[k, KNEE_INDEX], g.qd[k, KNEE_INDEX])
        assert dbm0 == pytest.approx(float(a.dbm_m[k]), abs=1e-9)


def test_gait_clock_of_a_rollover_gait_follows_its_events():
    """The clock's stance side and contact labels from the gait's events (hand calculation:
    the right foot is the root from the left toe-off to the right toe-off, double support from
    each heel strike to the other foot's toe-off); the paper-only evaluation is refused without
    a body."""
    rate = 100.0
    clock = GaitClock(UPRIGHT, rate, body=BODY)
    f = clock.t_grid_s / UPRIGHT.cycle_time_s
    to_l, hs_l, to_r = (float(UPRIGHT.events[e]) for e in EVENTS)
    right = (f >= to_l - 1e-9) & (f < to_r - 1e-9)
    double = (f < to_l - 1e-9) | ((f >= hs_l - 1e-9) & (f < to_r - 1e-9))
    rows = np.array(clock.rows)
    assert_allclose(rows[:, 0], right.astype(float))
    labels = np.array(CONTACT_PHASES)[rows[:, 1].astype(int)]
    assert np.array_equal(labels == "double", double)
    assert set(labels) <= set(CONTACT_PHASES)
    with pytest.raises(ValueError, match="paper's contact model"):
        GaitClock(UPRIGHT, rate)


def test_control_loop_runs_the_rollover_gait_and_its_feed_forward_is_the_cores():
    """The in-process control loop (gait clock, assist, driver guard and plant, safety
    evaluation) over one cycle of the upright gait at 100 Hz: every tick's feed-forward is
    analyze_gait's knee torque at the tick (1e-9 N m), the contact index is the clock's,
    the knees track within 1.5 deg, and each evaluated ZMP/DBM is the core's measured_balance at
    the delivered reading. (The DBM's margin is a property of the gait, not asserted here:
    see test_gait_upright.)"""
    from functools import partial

    from orthosis_ros.control.assist import AssistController, ControllerConfig
    from orthosis_ros.control.drive import Drive, guard_config
    from orthosis_ros.control.driver_guard import DriverGuard
    from orthosis_ros.control.loop import COL, ControlLoop, ObservationRing
    from orthosis_ros.control.safety import SafetyLimits, SafetyLogic
    from orthosis_ros.sim.plant import MotorConfig, winding_step
    from orthosis_ros.sim.sensors import SensorFaults
    from test_control_loop import DRIVER_P

    rate = 100.0
    table = reference_table(BODY, UPRIGHT, MECH, rate)
    vp = dict(DRIVER_P, rate_hz=rate)
    drive = Drive(vp, table, DriverGuard(guard_config(vp)), KneePlant(BODY, UPRIGHT, table),
                  SensorFaults(vp, 0), partial(winding_step, MotorConfig()), np.full(2, 25.0))
    sp = {"stale_periods": 10, "heartbeat_period_s": 0.01, "diagnostics_period_s": 1.0,
          "overrun_fault_periods": 10}
    clock = GaitClock(UPRIGHT, rate, cycles=1, body=BODY)
    loop = ControlLoop(clock, AssistController(BODY, UPRIGHT, MECH, rate, ControllerConfig()),
                       drive, SafetyLogic(SafetyLimits(dbm_margin_m=-1.0, dbm_warn_m=-1.0,
                                                       escalate_after=100)),
                       MeasuredBalance(BODY, UPRIGHT, rate), sp, ObservationRing(4096))
    now = [0.0]
    loop._now = lambda: now[0]
    n = clock.n_per_cycle
    for i in range(n):
        now[0] = i / rate
        assert loop.step(i * 10_000_000)
    r = np.array(list(loop.ring.take()), dtype=float)[:n]
    a = analyze_gait(BODY, UPRIGHT, t=r[:, COL["t_cycle_s"]])
    scale = np.abs(a.torque_nm[:, KNEE_INDEX]).max()
    assert_allclose(r[:, [COL["ff_r"], COL["ff_l"]]], a.torque_nm[:, KNEE_INDEX], rtol=0,
                    atol=1e-9 * scale)
    assert_allclose(r[:, COL["contact_index"]], np.array(clock.rows)[:, 1])
    assert loop.log == []
    meas = r[:, COL["n_delivered"]] > 0
    err = np.abs(r[meas][:, [COL["meas_q_r"], COL["meas_q_l"]]]
                 - r[meas][:, [COL["q_ref_r"], COL["q_ref_l"]]])
    assert err.max() < np.deg2rad(1.5)
    ev = np.flatnonzero(r[:, COL["evaluated"]] > 0)
    assert ev.size > n // 2
    for k in ev[::25]:
        z, dbm = measured_balance(BODY, UPRIGHT, float(r[k, COL["t_cycle_s"]]),
                                  r[k, [COL["meas_q_r"], COL["meas_q_l"]]],
                                  r[k, [COL["meas_qd_r"], COL["meas_qd_l"]]])
        assert r[k, COL["zmp_x_m"]] == pytest.approx(z, abs=1e-9)
        assert r[k, COL["dbm_m"]] == pytest.approx(dbm, abs=1e-9)


def test_phase_table_and_wearer_on_a_rollover_gait():
    """The estimators' and the wearer's phase table on the upright gait: at the nominal rate
    (no phase acceleration) its feed-forward ``G + r^2 V`` is analyze_gait's knee torque at the
    nodes (1e-9 of the peak), and at another rate and acceleration ``G + r^2 V + a W`` is the
    core on the time-scaled state (knee_torque_core); the thigh angle is the analysis' thigh
    segment from the vertical. The wearer's heel strikes are the gait's events and its foot
    switches the sole points on the floor (hand check at heel strike, mid-stance, pre-swing)."""
    from orthosis_ros.core.time_scaling import knee_torque_core, phase_table
    from orthosis_ros.sim.wearer import Wearer, contact_switches, heel_strike_phases

    pt = phase_table(BODY, UPRIGHT, 400)
    r = 1.0 / UPRIGHT.cycle_time_s
    a = analyze_gait(BODY, UPRIGHT, t=pt.phase * UPRIGHT.cycle_time_s)
    ff = pt.gravity_nm + r * r * pt.velocity_nm_s2
    scale = np.abs(a.torque_nm[:, KNEE_INDEX]).max()
    assert_allclose(ff, a.torque_nm[:, KNEE_INDEX], rtol=0, atol=1e-9 * scale)
    cols = [SEGMENTS.index("right_thigh"), SEGMENTS.index("left_thigh")]
    assert_allclose(pt.thigh_angle_rad, a.kinematics.theta[:, cols] - np.pi / 2, atol=1e-12)
    # off the nominal rate: exact in single support; in smooth double support the feet's
    # centres of pressure clip to their patches, so the torque is only piecewise affine in the
    # rate squared and the acceleration (measured: 3.7 N m at 1.25 times the cadence)
    r2, acc = 1.25 * r, 0.01
    core = knee_torque_core(BODY, UPRIGHT, pt.phase, r2, acc)
    scaled = pt.gravity_nm + r2 * r2 * pt.velocity_nm_s2 + acc * pt.accel_nm_s2
    single = ~pt.double_support
    assert_allclose(scaled[single], core[single], rtol=0, atol=1e-9 * scale)
    assert np.abs(scaled - core).max() <= 0.05 * scale
    to_l, hs_l, to_r = (float(UPRIGHT.events[e]) for e in EVENTS)
    assert heel_strike_phases(UPRIGHT) == (0.0, hs_l)
    sw = contact_switches(UPRIGHT, np.array([0.001, 0.3, to_r - 0.01, to_r + 0.05]), BODY)
    # [heel_r, toe_r, heel_l, toe_l]: right heel strike (left flat behind), right mid-stance
    # (left swinging), right pre-swing (heel up, toe down; left down), right swinging
    assert sw[0, 0] and not sw[0, 1] and sw[0, 2] and sw[0, 3]
    assert sw[1, 0] and sw[1, 1] and not sw[1, 2] and not sw[1, 3]
    assert not sw[2, 0] and sw[2, 1] and sw[2, 2] and sw[2, 3]
    assert not sw[3, 0] and not sw[3, 1]
    w = Wearer(BODY, UPRIGHT)
    assert_allclose(w.contacts(np.array([0.3 * 8.0])), sw[1:2])


def test_reprocess_of_a_rollover_run_is_the_monitors_and_controllers_core():
    """reprocess (bags) on the rollover gait at measured knees: the knee torques are the
    controller's core (core_knee_torque), the ZMP/DBM the monitor's (measured_balance), and at
    the reference knees everything is analyze_gait's."""
    from orthosis_ros.recording.reprocess import MeasuredStates, reprocess_states

    t = np.arange(0, UPRIGHT.cycle_time_s, 0.17)
    g = gait_samples(BODY, UPRIGHT, t)
    rng = np.random.default_rng(9)
    kq = g.q[:, KNEE_INDEX] + rng.normal(0.0, 0.03, (t.size, 2))
    kqd = g.qd[:, KNEE_INDEX] + rng.normal(0.0, 0.2, (t.size, 2))
    n = np.arange(t.size)
    out = reprocess_states(BODY, UPRIGHT, MECH, MeasuredStates(n, n, t, kq, kqd, 0))
    for i in range(0, t.size, 5):
        ref = core_knee_torque(BODY, UPRIGHT, float(t[i]), kq[i], kqd[i])[3]
        assert_allclose(out.torque_nm[i, KNEE_INDEX], ref, rtol=1e-9, atol=1e-9)
        z, dbm = measured_balance(BODY, UPRIGHT, float(t[i]), kq[i], kqd[i])
        assert out.table[i, -1] == pytest.approx(dbm, abs=1e-12)
    at_ref = reprocess_states(BODY, UPRIGHT, MECH, MeasuredStates(
        n, n, t, g.q[:, KNEE_INDEX], g.qd[:, KNEE_INDEX], 0))
    a = analyze_gait(BODY, UPRIGHT, MECH, t=t)
    assert_allclose(at_ref.torque_nm, a.torque_nm, rtol=0, atol=1e-9)
    assert_allclose(at_ref.table[:, -1], a.dbm_m, rtol=0, atol=1e-12)


@pytest.mark.parametrize("gait", [UPRIGHT, load_gait(CONFIG / "gait_reduced.yaml")],
                         ids=["upright", "crouch"])
def test_measured_state_feed_forward_wears_the_device_as_the_table_does(gait):
    """With a device the controller's table is the dressed body's; its measured-state fast
    path must be too: at the reference knees the feed-forward is the table's, and at measured
    knees it is core_knee_torque on the dressed body (it was the bare body's, ~8 N m low at the
    crouch gait's peak)."""
    from orthosis_ros.control.assist import AssistController, ControllerConfig

    device = load_device(CONFIG / "device.yaml")
    ctl = AssistController(BODY, gait, MECH, 25.0, ControllerConfig(use_measured_state=True),
                           device=device)
    tb = ctl.table
    rng = np.random.default_rng(2)
    for k in range(0, tb.t_s.size, 11):
        c = ctl.step(float(tb.t_s[k]), tb.q[k, KNEE_INDEX], tb.qd[k, KNEE_INDEX])
        assert_allclose(c.feedforward_torque_nm, tb.knee_torque_nm[k], rtol=0, atol=1e-9)
        kq = tb.q[k, KNEE_INDEX] + rng.normal(0.0, 0.04, 2)
        kqd = tb.qd[k, KNEE_INDEX] + rng.normal(0.0, 0.3, 2)
        c = ctl.step(float(tb.t_s[k]), kq, kqd)
        ref = core_knee_torque(ctl.body, gait, float(tb.t_s[k]), kq, kqd)[3]
        assert_allclose(c.feedforward_torque_nm, ref, rtol=1e-9, atol=1e-9)


def test_a_working_encoder_following_the_upright_gait_is_no_stuck_encoder():
    """The monitor's stuck-encoder check against a working 14-bit encoder that reads the
    reference knee exactly (quantised) over two cycles of the upright gait at 100 Hz: no trip.
    Around the knee's slow extremes (and its still stance knee's ends) the reference moves by
    more than 1e-5 rad a tick while the reading stays on one LSB for five ticks, which tripped
    DE_ENERGISE:encoder_stuck in the default run on this gait. A reading frozen while the
    reference moves by more than the encoder resolves still trips."""
    from orthosis_ros.control.safety import ENCODER_RESOLUTION_RAD, StuckEncoder
    from orthosis_ros.nodes.safety_monitor import SafetyMonitor

    tb = reference_table(BODY, UPRIGHT, MECH, 100.0)
    ref = np.vstack([tb.q[:, KNEE_INDEX]] * 2)
    lsb = 2 * np.pi / 2**14
    st = StuckEncoder(steps=5)
    hits = [st.update(np.round(r / lsb) * lsb, r) for r in ref]
    assert not any(hits)
    # the old criterion (a reference step over 1e-5 rad, no total change) tripped on the
    # first upright design; the redesign (41.8 mm DBM) holds no reading that long, so that
    # case is no longer this gait's (the node's check, at the driver's reference speed:
    # test_faults.test_stuck_encoder_of_the_monitor_at_the_drivers_reference_speed)
    assert not any(SafetyMonitor._stuck_encoder({"rate_hz": 100.0}).update(
        np.round(r / lsb) * lsb, r) for r in ref)
    st = StuckEncoder(steps=5)  # frozen while the reference moves by 2 mrad a tick
    moving = [(0.5 + 0.002 * k, 0.3) for k in range(8)]
    assert [st.update((0.4, 0.3), r) for r in moving[:6]] == [False] * 4 + [True, True]
    assert 4 * 0.002 > ENCODER_RESOLUTION_RAD


@pytest.mark.parametrize("gait, body, dt", [(UPRIGHT, DRESSED, 0.02),
                                            (CASES["every_phase"][0], BODY, 0.004)],
                         ids=["upright_with_device", "every_phase"])
def test_wearer_folded_rows_are_the_cores_over_a_cycle_with_a_cadence_step(gait, body, dt):
    """The simulated wearer's fast rollover step (the rows folded per load case,
    core.sample_knee_dynamics) against the old formula, its core path (the interpolated
    time-scaled row through knee_rows_rolling: three to five core evaluations), over a whole
    cycle with the cadence stepping to 1.25 times a quarter cycle in: at every step the rows
    A, c and the solved knees from the same state (measured knees moved off the reference) to
    1e-9, and two wearers stepped side by side under the same device torques to 1e-9. In single
    support and rear-loaded double support the rows at the reference accelerations are also
    Pinocchio's knee torques (front-rooted rows: the front toe keeps its reference motion,
    which the rear-rooted RNEA does not model)."""
    from orthosis_ros.sim.wearer import SensorConfig, Wearer, parse_cadence_schedule

    T = gait.cycle_time_s
    sched = parse_cadence_schedule(f"step:1.0,1.25@{0.25 * T:.6f}s")

    def wearer(folded):
        return Wearer(body, gait, sched, sensors=SensorConfig.ideal(), folded_rows=folded,
                      plant_kwargs={"patient_share": 0.3})
    new, old = wearer(True), wearer(False)
    assert new._roll_rows is not None and old._roll_rows is None
    new.start_plant()
    old.start_plant()
    rng = np.random.default_rng(5)
    seen, n_pin, n_step = set(), 0, 0
    while float(new.phase(new.t_s)) < 1.0:
        phi, r, a = new.truth(new.t_s)
        q, qd, qdd, *sample = new._rolling_sample(phi % 1.0, r, a)
        kq = q[KNEE_INDEX] + rng.normal(0.0, 0.03, 2)
        kqd = qd[KNEE_INDEX] + rng.normal(0.0, 0.2, 2)
        A, c, solved = new._roll_rows.knee_rows_at(q, qd, qdd, *sample, kq, kqd)
        row = old._rolling_row(phi % 1.0, r, a)
        qs, qds = row.q[0].copy(), row.qd[0].copy()
        qs[KNEE_INDEX], qds[KNEE_INDEX] = kq, kqd
        A0, c0, solved0 = knee_rows_rolling(body, row, qs, qds)
        assert tuple(solved0) == solved
        assert_allclose(A, A0, rtol=1e-9, atol=1e-9)
        assert_allclose(c, c0, rtol=1e-9, atol=1e-9)
        double, share = bool(row.double_support[0]), row.rear_share
        kind = "single" if not double else ("front" if share[0] < 0.5 else "rear")
        seen.add(kind)
        n_step += 1
        if kind != "front" and n_step % 5 == 0:
            n_pin += 1
            tau = A @ row.qdd[0, KNEE_INDEX] + c
            ref = pin_knees(body, row, 0, qs, qds)
            scale = max(1.0, float(np.abs(ref).max()))
            sel = np.array(solved)
            assert_allclose(tau[sel], ref[sel], rtol=0, atol=1e-9 * scale)
        dev = rng.normal(0.0, 10.0, 2)
        acc = new.step(dt, dev)
        acc0 = old.step(dt, dev)
        assert new.t_s == old.t_s
        assert_allclose(acc, acc0, rtol=1e-9, atol=1e-9)
        assert_allclose(new.plant.q, old.plant.q, rtol=0, atol=1e-9)
        assert_allclose(new.plant.qd, old.plant.qd, rtol=0, atol=1e-9)
        assert_allclose(new.plant.applied_torque_nm, old.plant.applied_torque_nm, rtol=1e-9,
                        atol=1e-9)
    assert seen == {"single", "rear", "front"}
    assert n_pin >= 30
