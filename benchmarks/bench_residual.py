"""The motion-against-torque residual of the driver guard over normal runs: the measurement its
bound (``sim_driver.residual_bound_nm``) is set from.

Run: ``python benchmarks/bench_residual.py [--rates 100 500] [--bound 300] [--cycles 2]
[--repeat N]``; ``--holds``: the wearer's torque after a hold instead (one process), what
``residual_settle_s`` is set from.

Each run (on a ROS domain of its own, leased as the tests lease theirs) is ``orthosis bringup``
on its defaults (the simulated wearer with the EKF phase
estimate and the cadence step ``step:1.0,1.15@8s`` on the upright gait since session 10, the
orthosis's own mass on the leg), then
``--paper-clock``, then ``--mode loop`` (the paper's clock in one process), at each rate, with
``--record`` to a temporary bag. The residual's distribution is the driver's own count, its last
``/diagnostics`` value ``residual_nm`` (``|r|`` of every judged knee-step: p50, p99, p99.9, max,
the number of knee-steps). ``--bound`` is the bound the runs use (300 N m, the largest allowed:
no trip of this check disturbs the measurement; ``--bound 0`` keeps the configured one, to check
that the chosen bound gives no trip). Printed per run: the distribution, the safety events and
what the driver latched.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orthosis_ros.recording.mcap_reader import read_bag  # noqa: E402
from orthosis_ros.ros.domain_leases import lease_domain  # noqa: E402

RUNS = {"default": [], "paper-clock": ["--paper-clock"],
        "loop": ["--mode", "loop", "--paper-clock"]}


def run(name: str, rate: float, bound: float, cycles: int, tmp: Path) -> dict:
    params = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())
    for node in params.values():
        node["ros__parameters"]["rate_hz"] = rate
    if bound > 0:
        params["sim_driver"]["ros__parameters"]["residual_bound_nm"] = float(bound)
    pf = tmp / f"params_{name}_{rate:g}.yaml"
    pf.write_text(yaml.safe_dump(params))
    bag = tmp / f"bag_{name}_{rate:g}_{time.monotonic_ns()}"
    cmd = [sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--rate-hz",
           f"{rate:g}", "--cycles", str(cycles), "--params-file", str(pf), "--record",
           str(bag), *RUNS[name]]
    t0 = time.perf_counter()
    domain, lock = lease_domain()  # a domain of its own: no other run's nodes are heard
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600,
                           env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
    finally:
        lock.close()
    wall = time.perf_counter() - t0
    last = None
    for topic, _, _, msg in read_bag(bag, ["/diagnostics"]):
        for st in msg.status:
            if st.name == "orthosis/sim_driver":
                last = {kv.key: kv.value for kv in st.values}
    events = [ln.strip() for ln in p.stdout.splitlines() if "safety" in ln.lower()]
    return {"rc": p.returncode, "wall_s": wall, "diag": last or {}, "events": events,
            "tail": p.stdout.strip().splitlines()[-12:] + p.stderr.strip().splitlines()[-3:]}


def holds(rates) -> None:
    """In one process: the simulated wearer (sim.wearer.Wearer, sensors with noise, cadence
    1.0) under the driver guard with the table's feed-forward; a hold (the monitor's passing
    STOP_ASSIST) of 0.3 s or 1.0 s at six points of the cycle; the residual's largest ``|r|``
    from the end of the hold on, and from 1, 2, 3 s after it (the judging is off here: this is
    what ``residual_settle_s`` is set from)."""
    import numpy as np

    from orthosis_ros.control.drive import knee_model
    from orthosis_ros.control.driver_guard import DriverGuard, GuardConfig, GuardMode
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.device import dressed_body, load_device_option
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.core.reference import reference_table
    from orthosis_ros.sim.wearer import SensorConfig, Wearer, parse_cadence_schedule
    cfg = ROOT / "config"
    mech = fb.load_mechanism(cfg / "mechanism_paper.yaml")
    body = dressed_body(load_body(cfg / "body.yaml"), load_device_option(cfg / "device.yaml"),
                        mech)
    gait = load_gait(cfg / "gait_reduced.yaml", cycle_time_s=8.0)
    print("| rate | hold at s, for s | max |r| N m from the hold's end / +1 s / +2 s / +3 s |")
    print("| --- | --- | --- |")
    for rate in rates:
        tb = reference_table(body, gait, mech, rate)
        rows = knee_model(body, gait, tb)
        n, dt = tb.t_s.size, 1.0 / rate
        for at in (0.2, 1.0, 2.0, 3.2, 4.5, 6.0):
            for length in (0.3, 1.0):
                w = Wearer(body, gait, parse_cadence_schedule("constant:1.0"),
                           rng=np.random.default_rng(0), sensors=SensorConfig(),
                           plant_kwargs=dict(patient_share=0.0))
                p = w.start_plant()
                g = DriverGuard(GuardConfig(rate_hz=rate, residual_bound_nm=1e3,
                                            residual_settle_s=0.0), rows)
                seen = []
                for i in range(int(9.0 * rate)):
                    now = i * dt
                    k = int(round(float(w.phase(w.t_s)) % 1.0 * n)) % n
                    hold = at <= now < at + length
                    g.heartbeat(now, i + 1, 2 if hold else 0,
                                ("phase_unconfident",) if hold else ())
                    g.reference(now)
                    g.command(now, tb.knee_torque_nm[k])
                    out = g.step(now, w.sense_knees(w.t_s), p.qd.copy(), tb.dknee_dpinion[k],
                                 bool(tb.double_support[k]), None, tick=k)
                    w.step(dt, np.array(out.knee_torque_nm))
                    g.observe(now, p.qd.copy(), dt)
                    if now >= at + length and out.mode == GuardMode.ASSIST:
                        seen.append((now - at - length, np.nanmax(np.abs(g.residual.r))))
                x = np.array(seen)
                cols = [x[x[:, 0] >= t, 1].max() if np.any(x[:, 0] >= t) else math.nan
                        for t in (0.0, 1.0, 2.0, 3.0)]
                print(f"| {rate:g} Hz | {at:g}, {length:g} | "
                      + " / ".join(f"{c:.0f}" for c in cols) + " |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    ap.add_argument("--runs", nargs="+", default=list(RUNS), choices=list(RUNS))
    ap.add_argument("--bound", type=float, default=300.0)
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1, help="runs of each setting")
    ap.add_argument("--holds", action="store_true",
                    help="instead: the wearer's torque after a hold, in one process")
    args = ap.parse_args(argv)
    if args.holds:
        holds(args.rates)
        return 0
    print(f"load: {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f}")
    print("| run | rate | residual |r| N m: p50 / p99 / p99.9 / max (knee-steps) | bound | "
          "latched | exit |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as d:
        for name in args.runs:
            for rate in [x for x in args.rates for _ in range(args.repeat)]:
                r = run(name, rate, args.bound, args.cycles, Path(d))
                res = r["diag"].get("residual_nm", "")
                dist, _, bound = res.partition(";bound=")
                kv = dict(x.split("=") for x in dist.split(",") if "=" in x)
                print(f"| {name} | {rate:g} Hz | {kv.get('p50')} / {kv.get('p99')} / "
                      f"{kv.get('p999')} / {kv.get('max')} ({kv.get('n')}; longest over "
                      f"the bound {kv.get('longest_over')} steps) | {bound} | "
                      f"{r['diag'].get('latched', '?') or '-'} | {r['rc']} |", flush=True)
                print("\n".join("    " + x for x in r["events"]), flush=True)
                if r["rc"] != 0 or r["diag"].get("latched"):
                    print("\n".join("    " + x for x in r["tail"]), flush=True)
    print(f"load after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
