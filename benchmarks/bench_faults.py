"""Fault reactions of the driver's guard on the simulated wearer: time to the safe state, the
largest torques after the injection, and the knee flexion and DBM after the reaction, graded
(hold, then ramp in double support) against limp (zero torque at the trip).

Run: ``python benchmarks/bench_faults.py [--rates 100 500] [--inject-s 2.0]``.

In one process, on the driver's own clock: :class:`orthosis_ros.control.driver_guard.DriverGuard`
(the code the sim_driver node runs) between the assist controller's command
(:class:`orthosis_ros.control.assist.AssistController`, assist 1.0, the bringup default) and
:class:`orthosis_ros.sim.plant.KneePlant` (the documented patient model, ``patient_share`` 0),
the DBM from :class:`orthosis_ros.control.safety.MeasuredBalance`. Each fault is injected at
``--inject-s`` (2.0 s: right single support, the right knee loaded) into the guard's inputs as
the node would feed them: commands or heartbeats stop (stale), a second writer's command (the
node's writer check reports it; its command is refused), a command of 10x the limit, the
monitor's STOP_ASSIST, a current sensor 25 A high, a stuck or NaN encoder.

The motion-against-torque faults (``torque_delivery_*``: the plant receives that fraction of
the applied torque; ``encoder_offset_0.25rad``, ``encoder_slip_0.5rad_s``, and
``encoder_stuck_slow_ref``: frozen in the reference's slow window) are injected one cycle
later (10.0 s, the same phase, once assist has run its ``residual_settle_s``; the stuck one at
9.56 s), and their periods count from the fault becoming detectable: the first step whose
one-step residual (the guard's without its filter and persistence) is over the bound, or for
the stuck encoder the reference-speed check's first moving step when the residual never is.

Printed per fault and rate: periods from the injection to the safe state (against the bound of
the issue: 10 periods, 20 for a stale input and never under 20 ms), the largest applied knee and
pinion torque after the injection (against the 300 N m knee limit and the 20 N m pinion limit;
for ``over_current`` the periods count from the first reading at the 40 A limit, when the fault
shows),
and over the 1.5 s after the injection the largest right-knee flexion and the smallest DBM,
for the graded reaction and for limp; the reference is the same run without a fault.
The node-level versions of these faults (outside injectors) are test/test_faults.py's.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orthosis_ros.control.assist import AssistController, ControllerConfig  # noqa: E402
from orthosis_ros.control.drive import knee_model  # noqa: E402
from orthosis_ros.control.driver_guard import (DriverGuard, GuardConfig,  # noqa: E402
                                               GuardMode)
from orthosis_ros.control.safety import MeasuredBalance  # noqa: E402
from orthosis_ros.core import fourbar as fb  # noqa: E402
from orthosis_ros.core.body import load_body  # noqa: E402
from orthosis_ros.core.gait import load_gait  # noqa: E402
from orthosis_ros.core.reference import KNEE_INDEX  # noqa: E402
from orthosis_ros.sim.plant import KneePlant  # noqa: E402

#: fault -> (bound in periods, stale?)
FAULTS = {
    "none": (None, False),
    "stale_command": (20, True),
    "heartbeat_lost": (20, True),
    "foreign_command": (10, False),
    "invalid_command": (10, False),
    "monitor_stop": (10, False),
    "over_current": (10, False),
    "encoder_stuck": (10, False),
    "encoder_nan": (10, False),
    # the motion-against-torque check (driver_guard.TorqueResidual): injected one cycle later
    # (10.0 s, the same phase), once assist has run its residual_settle_s; the periods count
    # from the fault becoming detectable (below)
    "torque_delivery_0": (10, False),
    "torque_delivery_0.5": (10, False),
    "encoder_offset_0.25rad": (10, False),
    "encoder_slip_0.5rad_s": (10, False),
    "encoder_stuck_slow_ref": (10, False),
}
#: the residual faults' injection time (s) when not ``--inject-s + cycle``: the stuck encoder
#: in the slow window of the reference (both knee rates under 0.2 rad/s, 9.55-9.65 s)
INJECT_AT = {"encoder_stuck_slow_ref": 9.56}
RESIDUAL_FAULTS = ("torque_delivery_0", "torque_delivery_0.5", "encoder_offset_0.25rad",
                   "encoder_slip_0.5rad_s", "encoder_stuck_slow_ref")


def run(rate_hz: float, fault: str, inject_s: float, limp: bool, world) -> dict:
    body, gait, ctl, bal, rows = world
    tb = ctl.table
    n = tb.t_s.size
    guard = DriverGuard(GuardConfig(rate_hz=rate_hz), rows)
    plant = KneePlant(body, gait, tb, patient_share=0.0)
    dt = 1.0 / rate_hz
    if fault in RESIDUAL_FAULTS:
        inject_s = INJECT_AT.get(fault, inject_s + gait.cycle_time_s)
    k_inj = int(round(inject_s * rate_hz))
    k_detect = None  # residual faults: the first step whose one-step residual is over the bound
    bound = guard.config.residual_bound_nm
    slip = 0.0
    k_end = k_inj + int(round(1.5 * rate_hz))
    safe_k = None
    tau_max = pin_max = 0.0
    flex, dbm_min = -math.inf, math.inf
    q_enc = plant.q.copy()
    seq = 0
    k_seen = None  # over_current: the first step whose reading is at the limit
    for k in range(k_end):
        now = k * dt
        kc = k % n
        faulty = fault != "none" and k >= k_inj
        seq += 1
        if not (faulty and fault == "heartbeat_lost"):
            level, reasons = (2, ("dbm_below_margin",)) if faulty and fault == "monitor_stop" \
                else (0, ())
            guard.heartbeat(now, seq, level, reasons)
        guard.reference(now)
        cmd = ctl.tick(kc / rate_hz)[6:8]
        if faulty and fault == "foreign_command":
            guard.writer_fault(now, "knee/command", "/intruder (2 writers)")  # refused
        elif faulty and fault == "invalid_command":
            guard.command(now, (3000.0, 3000.0))
        elif not (faulty and fault == "stale_command"):
            guard.command(now, cmd)
        if faulty and limp and guard.latched:
            guard.trip(now, "over_current", True, "limp comparison")  # zero torque
        qd_enc = qd_stuck if faulty and fault == "encoder_stuck_slow_ref" and k > k_inj \
            else plant.qd.copy()  # noqa: F821 (set at the injection)
        if faulty and fault == "encoder_slip_0.5rad_s":
            qd_enc = qd_enc + 0.5
        out = guard.step(now, q_enc, qd_enc, tb.dknee_dpinion[kc],
                         bool(tb.double_support[kc]), tb.qd[kc, KNEE_INDEX], tick=kc)
        if faulty and safe_k is None and out.mode >= GuardMode.HOLD:
            safe_k = k
        delivered = np.array(out.knee_torque_nm)
        if faulty and fault.startswith("torque_delivery_"):
            delivered = delivered * float(fault.rsplit("_", 1)[1])
        A, c, judged = rows(kc, q_enc, qd_enc)  # the one-step residual, for "detectable"
        plant.step_tick(kc, dt, delivered)
        current = np.array(out.current_a) + (25.0 if faulty and fault == "over_current" else 0)
        if fault == "over_current" and k_seen is None and np.max(np.abs(current)) >= 40.0:
            k_seen = k + 1  # the reading reaches the limit: from here the fault shows
        guard.measured(now, current)
        q_enc = plant.q.copy()
        qd_next = plant.qd.copy()
        if faulty and fault == "encoder_offset_0.25rad":
            q_enc = q_enc + 0.25
        if faulty and fault == "encoder_slip_0.5rad_s":
            slip += 0.5 * dt
            q_enc, qd_next = q_enc + slip, qd_next + 0.5
        if fault == "encoder_stuck_slow_ref" and k >= k_inj:
            if k == k_inj:
                q_stuck, qd_stuck = q_enc.copy(), qd_next.copy()  # noqa: F841
            q_enc, qd_next = q_stuck.copy(), qd_stuck.copy()
        guard.observe(now, qd_next, dt)
        d = A @ ((qd_next - qd_enc) / dt) + c - np.array(out.knee_torque_nm)
        if fault in RESIDUAL_FAULTS and faulty and k_detect is None and out.mode == 0 and any(
                j and abs(x) > bound for j, x in zip(judged, d)):
            k_detect = k + 1  # from the next step on, a perfect observer would see it
        if faulty and fault == "encoder_stuck":
            q_enc = q_stuck if k > k_inj else q_enc  # noqa: F821 (set at the injection)
        if fault == "encoder_stuck" and k == k_inj:
            q_stuck = q_enc.copy()  # noqa: F841
        if faulty and fault == "encoder_nan":
            q_enc = np.full(2, np.nan)
        if k >= k_inj:
            tau_max = max(tau_max, float(np.max(np.abs(out.knee_torque_nm))))
            pin_max = max(pin_max, float(np.max(np.abs(out.pinion_torque_nm))))
            flex = max(flex, float(np.degrees(plant.q[0])))
            dbm_min = min(dbm_min, bal.at_tick((k + 1) % n, plant.q, plant.qd)[1])
    if fault == "encoder_stuck_slow_ref" and k_detect is None:
        # not seen by the residual: the reference-speed check sees it from the first step the
        # reference moves faster than its 0.2 rad/s
        k_detect = next(k for k in range(k_inj, k_end) if np.abs(
            tb.qd[k % n, KNEE_INDEX]).max() > guard.config.stuck_reference_speed_rad_s)
        moving = True
    else:
        moving = False
    k0 = k_seen if k_seen is not None else k_detect if k_detect is not None else k_inj
    return {"periods": None if safe_k is None else safe_k - k0 + 1, "tau": tau_max,
            "latched": ",".join(guard.reasons()),
            "after_s": None if k_detect is None else (k_detect - k_inj) / rate_hz,
            "moving": moving,
            "pinion": pin_max, "flex_deg": flex, "dbm_mm": 1e3 * dbm_min}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    ap.add_argument("--inject-s", type=float, default=2.0)
    args = ap.parse_args(argv)
    body = load_body(ROOT / "config" / "body.yaml")
    gait = load_gait(ROOT / "config" / "gait_reduced.yaml")
    mech = fb.load_mechanism(ROOT / "config" / "mechanism_paper.yaml")
    print("| rate | fault | periods to safe (bound) | max knee / 300 N m | max pinion / 20 N m "
          "| graded: flexion deg, min DBM mm | limp: flexion deg, min DBM mm |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    t0 = time.perf_counter()
    for rate in args.rates:
        ctl = AssistController(body, gait, mech, rate, ControllerConfig(1.0))
        # the plant wears the brace, as the driver node's (the controller's dressed body)
        world = (ctl.body, gait, ctl, MeasuredBalance(ctl.body, gait, rate),
                 knee_model(ctl.body, gait, ctl.table))
        for fault, (bound, stale) in FAULTS.items():
            g = run(rate, fault, args.inject_s, False, world)
            lm = run(rate, fault, args.inject_s, True, world) if fault != "none" else g
            if bound is None:
                per = "-"
            else:
                b = bound if not stale else f"{bound}, >= {max(0.02 * rate, 1):.0f}"
                per = f"{g['periods']} ({b})"
            if fault in RESIDUAL_FAULTS:  # which check tripped, and when it became visible
                seen = ("not detectable: no trip" if g["after_s"] is None
                        else f"the reference over 0.2 rad/s {g['after_s']:.2f} s after "
                        "injection" if g["moving"]
                        else f"detectable {g['after_s']:.2f} s after injection")
                per = per.replace("None", "-") + f" [{g['latched'] or '-'}; {seen}]"
            print(f"| {rate:g} Hz | {fault} | {per} | {g['tau']:.1f} ({g['tau'] / 300:.2f}) | "
                  f"{g['pinion']:.2f} ({g['pinion'] / 20:.2f}) | {g['flex_deg']:.1f}, "
                  f"{g['dbm_mm']:.1f} | {lm['flex_deg']:.1f}, {lm['dbm_mm']:.1f} |")
    print(f"({time.perf_counter() - t0:.1f} s; the 'none' rows are the reference: the same run "
          "without a fault)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
