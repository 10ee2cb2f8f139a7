"""The simulated wearer's step as the driver takes it: rollover gait against the paper's flat foot.

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/bench_wearer.py [--cycles 2]
[--gait-rollover config/gait_upright.yaml] [--gait-flat config/gait_reduced.yaml]``. Offline,
no ROS.

What the simulated driver does per tick in wearer mode (``nodes/sim_driver.py``
``_step_wearer`` and ``_encoder``): ``Wearer.step`` by the 10 ms between stamps under a device
torque, then the thigh IMU, the foot switches, the truth and the knee encoders at the new time.
The wearer wears the device (``dressed_body``, as the driver's) and walks on bringup's default
cadence schedule (``step:1.0,1.25@8s``) with the default sensors, at 100 Hz.

Three wearers, stepped in rounds of :data:`ROUND` ticks each in turn, so that the machine's
load falls on all of them alike:

* ``flat``: the paper's flat-foot gait (its path has not changed);
* ``rollover``: the rollover gait, the knees' rows folded per load case
  (:class:`orthosis_ros.core.sample_knee_dynamics.SampleKneeDynamics`);
* ``rollover old``: the same gait through the old path, three to five evaluations of the
  vectorised core per step (:func:`orthosis_ros.sim.plant.knee_rows_rolling`,
  ``Wearer(folded_rows=False)``: the code of main before the change).

Prints the p50, p99 and mean per tick (ms), the ratios rollover / flat (target <= 1.5) and
new / old, and the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import dressed_body, load_device_option
from orthosis_ros.core.gait import load_gait
from orthosis_ros.sim.wearer import SensorConfig, Wearer, parse_cadence_schedule

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
RATE_HZ = 100.0
ROUND = 50  # ticks per wearer per round


def driver_tick(w: Wearer, device_nm) -> None:
    """One tick of the simulated driver's wearer mode (sim_driver._step_wearer, _encoder)."""
    w.step(1.0 / RATE_HZ, device_nm)
    t = w.t_s
    w.sense_thigh(t)
    w.sense_contacts(t)
    w.truth(t)
    w.sense_knees(t)
    w.phase(w.t_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=float, default=2.0, help="gait cycles per wearer")
    ap.add_argument("--gait-rollover", type=Path, default=CONFIG / "gait_upright.yaml")
    ap.add_argument("--gait-flat", type=Path, default=CONFIG / "gait_reduced.yaml")
    args = ap.parse_args()
    load0 = os.getloadavg()
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    body = dressed_body(load_body(CONFIG / "body.yaml"),
                        load_device_option(CONFIG / "device.yaml"), mech)
    sched = parse_cadence_schedule("step:1.0,1.25@8s")
    gaits = {"flat": load_gait(args.gait_flat), "rollover": load_gait(args.gait_rollover)}
    for name, g in gaits.items():
        want = "rollover" if name == "rollover" else "paper"
        if g.contact_model != want:
            raise SystemExit(f"bench_wearer: {name} gait has contact_model "
                             f"{g.contact_model!r}, expected {want!r}")
    cases = {}
    for name, gait, folded in (("flat", gaits["flat"], True),
                               ("rollover", gaits["rollover"], True),
                               ("rollover old", gaits["rollover"], False)):
        t0 = time.perf_counter()
        w = Wearer(body, gait, sched, rng=np.random.default_rng(0), sensors=SensorConfig(),
                   folded_rows=folded)
        w.start_plant()
        cases[name] = (w, [], time.perf_counter() - t0)
    n = int(round(args.cycles * gaits["rollover"].cycle_time_s * RATE_HZ))
    rng = np.random.default_rng(1)
    device = rng.normal(0.0, 5.0, (n, 2))
    done = 0
    while done < n:
        m = min(ROUND, n - done)
        for w, times, _ in cases.values():
            for i in range(done, done + m):
                a = time.perf_counter()
                driver_tick(w, device[i])
                times.append(time.perf_counter() - a)
        done += m
    load1 = os.getloadavg()
    stats = {}
    print(f"bench_wearer: {n} ticks per wearer at {RATE_HZ:g} Hz, rounds of {ROUND}; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after")
    print(f"{'case':<14} {'build s':>8} {'p50 ms':>8} {'p99 ms':>8} {'mean ms':>8}")
    for name, (w, times, build_s) in cases.items():
        ms = np.asarray(times) * 1e3
        stats[name] = (np.percentile(ms, 50), np.percentile(ms, 99), ms.mean())
        print(f"{name:<14} {build_s:8.2f} {stats[name][0]:8.3f} {stats[name][1]:8.3f} "
              f"{stats[name][2]:8.3f}")
    for label, num, den in (("rollover / flat", "rollover", "flat"),
                            ("rollover old / flat", "rollover old", "flat"),
                            ("rollover new / old", "rollover", "rollover old")):
        r = [a / b for a, b in zip(stats[num], stats[den])]
        print(f"{label:<22} p50 {r[0]:.2f}  p99 {r[1]:.2f}  mean {r[2]:.2f}")


if __name__ == "__main__":
    main()
