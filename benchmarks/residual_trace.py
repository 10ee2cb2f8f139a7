"""The driver's motion-against-torque residual per step in one main job: how close a normal
run comes to the trip (README, "The run's default").

Run: ``python benchmarks/residual_trace.py [--json OUT] [--repeat N] [bringup args ...]``, e.g.
``python benchmarks/residual_trace.py --repeat 5`` (the main job on its defaults) or
``... -- --gait config/gait_reduced.yaml``. Each run is ``orthosis bringup`` in this process
(``--mode single``: the simulated driver's guard is this process's), with the guard's
``observe`` wrapped to read, after each judged step, the residual, its allowances (the wearer's
expected share, the phase and the cadence sensitivity), the step's tick and the wearer's true
phase. Printed per run: the bringup's safety events, the largest reading over its allowances,
the largest level held for the guard's ``residual_steps`` steps running (what trips at the
bound), where, and the judged knee-steps; the bound is the driver's ``residual_bound_nm``.
The reference is the trip itself: a held level over the bound de-energises the knee.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orthosis_ros.commands import bringup  # noqa: E402
from orthosis_ros.control import driver_guard as dg  # noqa: E402
from orthosis_ros.nodes import sim_driver as sd  # noqa: E402
from orthosis_ros.ros.domain_leases import lease_domain  # noqa: E402


def trace(args: list[str]) -> tuple[list[dict], str, int]:
    """One bringup with ``args``: the judged steps, its printed summary, its exit status."""
    log, ctx = [], {}
    adv, obs = sd.SimDriver._advance, dg.DriverGuard.observe

    def advance(self, t_cycle, stamp):
        n = self.table.t_s.size
        ctx["kref"] = int(round(t_cycle * self.p["rate_hz"])) % n
        w = self.wearer
        ctx["ktrue"] = math.nan if w is None else float(w.phase(w.t_s)) % 1.0 * n
        ctx["t"] = math.nan if w is None else float(w.t_s)
        return adv(self, t_cycle, stamp)

    def observe(self, now_s, qd, dt_s):
        res = self.residual
        pending = res is not None and res._pending is not None
        obs(self, now_s, qd, dt_s)
        if not pending or not any(res.judged):
            return
        ex = [abs(r) - a - p - c for r, a, p, c, j in zip(
            res.r, res.allowance_nm, res.phase_allowance_nm, res.cadence_allowance_nm,
            res.judged) if j]
        log.append({"t_s": ctx.get("t"), "tick": ctx.get("kref"), "true_tick": ctx.get("ktrue"),
                    "excess_nm": max(ex), "knees": len(ex), "bound_nm": self.config.residual_bound_nm,
                    "steps": self.config.residual_steps})

    sd.SimDriver._advance, dg.DriverGuard.observe = advance, observe
    out = io.StringIO()
    try:
        with redirect_stdout(out):
            rc = bringup.main(["--mode", "single", *args])
    finally:
        sd.SimDriver._advance, dg.DriverGuard.observe = adv, obs
    return log, out.getvalue(), rc


def summarise(log: list[dict]) -> dict:
    """The largest reading over its allowances and the largest level held ``steps`` running."""
    if not log:
        return {"judged": 0}
    ex = [e["excess_nm"] for e in log]
    m = log[0]["steps"]
    held = [min(ex[i:i + m]) for i in range(len(ex) - m + 1)]
    i, j = max(range(len(ex)), key=ex.__getitem__), max(range(len(held)), key=held.__getitem__)
    return {"judged": len(ex), "knee_steps": sum(e["knees"] for e in log), "bound_nm": log[0]["bound_nm"], "largest_nm": ex[i],
            "largest_at": log[i], "held_nm": held[j], "held_at": log[j]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", default=None, help="write every run's judged steps here")
    ap.add_argument("bringup_args", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    extra = [x for x in a.bringup_args if x != "--"]
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    runs = []
    for k in range(a.repeat):
        domain, lock = lease_domain()  # a domain of its own: no other run's nodes are heard
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        try:
            log, text, rc = trace(extra)
        finally:
            lock.close()
        s = summarise(log)
        events = next((ln.strip() for ln in text.splitlines() if "safety events" in ln), "?")
        runs.append({"rc": rc, "summary": s, "steps": log})
        if not s["judged"]:
            print(f"run {k + 1}: rc {rc}, {events}, no judged step")
            continue
        la, ha = s["largest_at"], s["held_at"]
        print(f"run {k + 1}: rc {rc}, {events}; judged knee-steps {s['knee_steps']}; largest over "
              f"its allowances {s['largest_nm']:.1f} N m (tick {la['tick']}, wearer at "
              f"{la['true_tick']:.2f}); held {log[0]['steps']} steps running "
              f"{s['held_nm']:.1f} N m (tick {ha['tick']}); bound {s['bound_nm']:g} N m: "
              f"margin {s['bound_nm'] - s['held_nm']:.1f} N m")
    if a.json:
        Path(a.json).write_text(json.dumps(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
