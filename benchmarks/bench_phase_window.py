"""The driver's phase sensitivity over the estimator's phase uncertainty
(``control.drive.knee_model(..., phase_sensitivity=True)``, ``phase_uncertainty_ticks=w``): what
its start-up table costs, what a tick costs, what it does to the bound, and how often the
EKF's uncertainty on the simulated wearer is over the table's cap (no knee judged).

1. Start-up: ``knee_model`` with the sensitivity table less ``knee_model`` without it, at 100
   and 500 Hz, on each gait, with the cap 0.15 s (the default) and 0.4 s; the ratio against one
   ``MeasuredKneeDynamics.knee_rows`` call measured in the same run (the old per-tick half-tick
   sensitivity took 20 of them, ~1-2 ms, the first time a tick was judged). And one
   ``rows(k, q, qd, gamma, u, phase_uncertainty_ticks=w)`` call, p50 / p99 over the table's
   ticks: the first at each tick, then again, against the same call (the second) of the model
   without the sensitivity (no look-up).
2. Coverage, 100 Hz: the phase sensitivity and the whole bound (80 N m plus the phase and the
   cadence allowances at 1 +- 0.21) max / p99 / p50 over the judged knee-ticks at w = 0, 2.5 and
   7 ticks, and the judged knee-ticks' share of the table clock's.
3. The EKF on the simulated wearer (2 % stride variability, the default sensors, the main job's
   cadence step ``step:1.0,1.25@8s``), after the first 3 strides: its own w (3 sigma of its
   phase, ticks at 100 Hz) p50 / p90 / max; and with the driver's model at its tick, cadence,
   ``u`` and ``w``, for the cap 0.15 s and a wider one, the share of ticks over the cap (no knee
   judged), the judged knee-ticks' share of the table clock's, the whole bound max / p99 / p50
   and the table's start-up.

An analysis with a timing, not a test. Run: ``.venv/bin/python benchmarks/bench_phase_window.py``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from orthosis_ros.control.drive import PHASE_UNCERTAINTY_MAX_S, knee_model
from orthosis_ros.control.driver_guard import GuardConfig
from orthosis_ros.control.phase import ThighReference, make_estimator
from orthosis_ros.control.phase_base import PhaseInput
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import dressed_body, load_device_option
from orthosis_ros.core.fourbar import load_mechanism
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.reference import KNEE_INDEX, reference_table
from orthosis_ros.core.time_scaling import phase_table
from orthosis_ros.nodes.driver_cadence import CADENCE_SIGMAS, PHASE_SIGMAS
from orthosis_ros.sim.plant import KneePlant
from orthosis_ros.sim.wearer import SensorConfig, Wearer, parse_cadence_schedule

CONFIG = Path(__file__).resolve().parents[1] / "config"
GAITS = ("gait_reduced.yaml", "gait_upright.yaml")
K = KNEE_INDEX


def setup(gait_file: str, rate_hz: float):
    mech = load_mechanism(CONFIG / "mechanism_paper.yaml")
    body = dressed_body(load_body(CONFIG / "body.yaml"),
                        load_device_option(CONFIG / "device.yaml"), mech)
    gait = load_gait(CONFIG / gait_file)
    tb = reference_table(body, gait, mech, rate_hz)
    return body, gait, tb, KneePlant(body, gait, tb).knee_dynamics


def knee_rows_s(dyn, tb, calls: int = 3000) -> float:
    """The median of single ``knee_rows`` calls (s), over the ticks, states never repeated."""
    n = tb.t_s.size
    out = np.empty(calls)
    for i in range(calls):
        k = (i * 7) % n
        q = tb.q[k, K] + 1e-9 * i
        t = time.perf_counter()
        dyn.knee_rows(k, q, tb.qd[k, K])
        out[i] = time.perf_counter() - t
    return float(np.median(out))


def cost(gait_file: str, rate_hz: float, cap_s: float) -> dict:
    body, gait, tb, dyn = setup(gait_file, rate_hz)
    ref = knee_rows_s(dyn, tb)
    t = time.perf_counter()
    knee_model(body, gait, tb, dyn)
    bare = time.perf_counter() - t
    t = time.perf_counter()
    rows = knee_model(body, gait, tb, dyn, phase_sensitivity=True, max_phase_uncertainty_s=cap_s)
    full = time.perf_counter() - t
    ref2 = knee_rows_s(dyn, tb)
    n = tb.t_s.size
    w = 0.3 * rows.max_phase_uncertainty_ticks
    plain = knee_model(body, gait, tb, dyn)

    def per_tick(model, shift: float) -> tuple[float, float]:
        calls = []
        for k in range(n):
            q = tb.q[k, K] + shift
            t = time.perf_counter()
            model(k, q, tb.qd[k, K], 1.02, 0.2, phase_uncertainty_ticks=w)
            calls.append(time.perf_counter() - t)
        return 1e6 * np.median(calls), 1e6 * np.percentile(calls, 99)

    first = per_tick(rows, 0.0)
    again = per_tick(rows, 1e-9)
    per_tick(plain, 2e-9)  # its lazy per-tick terms first
    without = per_tick(plain, 3e-9)
    ref = min(ref, ref2)
    return dict(startup_s=full - bare, ratio=(full - bare) / ref, knee_rows_us=1e6 * ref,
                first=first, again=again, without=without,
                table_mb=rows.phase_table_nbytes / 1e6)


def coverage(gait_file: str, ws=(0.0, 2.5, 7.0), gamma: float = 1.0, u: float = 0.21) -> dict:
    body, gait, tb, dyn = setup(gait_file, 100.0)
    rows = knee_model(body, gait, tb, dyn, phase_sensitivity=True)
    bound = GuardConfig().residual_bound_nm
    n = tb.t_s.size
    clock = sum(sum(rows(k, tb.q[k, K], tb.qd[k, K])[2]) for k in range(n))
    out = {}
    for w in ws:
        sens, whole = [], []
        for k in range(n):
            _, _, j, _, s, c = rows(k, tb.q[k, K], gamma * tb.qd[k, K], gamma, u,
                                    phase_uncertainty_ticks=w)
            sens += [x for x, y in zip(s, j) if y]
            whole += [bound + x + y for x, y, z in zip(s, c, j) if z]
        s, a = np.array(sens), np.array(whole)
        out[w] = (*(float(f(s)) for f in (np.max, lambda v: np.percentile(v, 99), np.median)),
                  *(float(f(a)) for f in (np.max, lambda v: np.percentile(v, 99), np.median)),
                  s.size / clock)
    return out


def ekf_trace(gait_file: str, spec: str = "step:1.0,1.25@8s", duration_s: float = 60.0,
              seed: int = 1, rate_hz: float = 100.0) -> dict:
    """The EKF on the simulated wearer, after its first 3 strides: per sample the estimate's
    phase (cycles), time scale ``gamma``, its 3-sigma ``u`` and the phase's 3 sigma in
    ticks of a ``rate_hz`` table (what the driver hands its guard)."""
    body = load_body(CONFIG / "body.yaml")
    gait = load_gait(CONFIG / gait_file)
    table = phase_table(body, gait)
    wearer = Wearer(body, gait, parse_cadence_schedule(spec), stride_cv=0.02,
                    sensors=SensorConfig(), rng=np.random.default_rng(seed), table=table)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    ang, rate = wearer.sense_thigh(t)
    sw = wearer.sense_contacts(t)
    phase = wearer.phase(t)
    est = make_estimator("ekf", ThighReference.from_table(table, gait))
    n = round(gait.cycle_time_s * rate_hz)
    out = []
    for a, b, c, x in zip(t, ang, rate, sw):
        e = est.update(PhaseInput(float(a), float(b), float(c), *map(bool, x)))
        out.append((e.phase, e.phase_rate_hz * gait.cycle_time_s,
                    CADENCE_SIGMAS * est.rate_sigma_hz * gait.cycle_time_s,
                    PHASE_SIGMAS * est.phase_sigma * n))
    keep = phase - phase[0] >= 3.0
    return dict(zip(("phase", "gamma", "u", "w"), np.array(out)[keep].T))


def live(gait_file: str, trace: dict, cap_s: float) -> dict:
    """Over the EKF's trace (:func:`ekf_trace`) at 100 Hz, the driver's model at the estimate's
    tick, ``gamma``, ``u`` and ``w`` with the cap ``cap_s``: the judged knee-ticks' share of the
    table clock's at the same ticks, the share of samples over the cap, the whole bound
    max / p99 / p50 over the judged knee-ticks, and the start-up of the table (s)."""
    body, gait, tb, dyn = setup(gait_file, 100.0)
    t0 = time.perf_counter()
    rows = knee_model(body, gait, tb, dyn, phase_sensitivity=True, max_phase_uncertainty_s=cap_s)
    startup = time.perf_counter() - t0
    bound = GuardConfig().residual_bound_nm
    n = tb.t_s.size
    whole, clock, over = [], 0, 0
    for ph, gamma, u, w in zip(trace["phase"], trace["gamma"], trace["u"], trace["w"]):
        k = int(round(ph * n)) % n
        clock += sum(rows(k, tb.q[k, K], tb.qd[k, K])[2])
        over += w > rows.max_phase_uncertainty_ticks
        _, _, j, _, s, c = rows(k, tb.q[k, K], gamma * tb.qd[k, K], gamma, u,
                                phase_uncertainty_ticks=w)
        whole += [bound + x + y for x, y, z in zip(s, c, j) if z]
    a = np.array(whole)
    return dict(judged=a.size / clock, over=over / len(trace["w"]), startup_s=startup,
                bound=(a.max(), np.percentile(a, 99), np.median(a)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", nargs="+", type=float, default=[100.0, 500.0])
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--caps", nargs="+", type=float, default=[PHASE_UNCERTAINTY_MAX_S, 0.4],
                    help="caps of the phase uncertainty (s) for the EKF's trace")
    args = ap.parse_args()
    for g in GAITS:
        print(g)
        if not args.skip_cost:
            for r, cap in ((r, cap) for r in args.rates for cap in args.caps):
                c = cost(g, r, cap)
                f, a, b = c["first"], c["again"], c["without"]
                print(f"  {r:g} Hz, cap {1000 * cap:g} ms: start-up {c['startup_s']:.2f} s = "
                      f"{c['ratio']:.0f} x one knee_rows ({c['knee_rows_us']:.1f} us), table "
                      f"{c['table_mb']:.1f} MB; a tick's rows p50 / p99: first {f[0]:.0f} / "
                      f"{f[1]:.0f} us, again {a[0]:.0f} / {a[1]:.0f}, without the sensitivity "
                      f"{b[0]:.0f} / {b[1]:.0f}", flush=True)
        for w, v in coverage(g).items():
            print(f"  w {w:g} ticks: phase sensitivity max {v[0]:.1f} / p99 {v[1]:.1f} / p50 "
                  f"{v[2]:.1f} N m; whole bound (1 +- 0.21) {v[3]:.1f} / {v[4]:.1f} / "
                  f"{v[5]:.1f} N m; {100 * v[6]:.1f} % of the clock's knee-ticks judged",
                  flush=True)
        tr = ekf_trace(g)
        w = tr["w"]
        print(f"  the EKF's w (3 sigma, ticks at 100 Hz) over {w.size} ticks: p50 "
              f"{np.median(w):.1f}, p90 {np.percentile(w, 90):.1f}, max {w.max():.1f}; u p50 "
              f"{np.median(tr['u']):.2f}", flush=True)
        for cap in args.caps:
            v = live(g, tr, cap)
            print(f"  cap {1000 * cap:g} ms: start-up {v['startup_s']:.2f} s; "
                  f"{100 * v['over']:.1f} % of the ticks over it; {100 * v['judged']:.1f} % of the clock's knee-ticks "
                  f"judged; the whole bound {v['bound'][0]:.1f} / {v['bound'][1]:.1f} / "
                  f"{v['bound'][2]:.1f} N m", flush=True)


if __name__ == "__main__":
    main()
