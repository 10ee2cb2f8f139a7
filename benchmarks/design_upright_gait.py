"""Search the upright gait's design parameters (core.gait_design_upright) under the run's limits.

Maximises the minimum DBM (``--objective dbm``, the default: among the designs that hold every
limit, the one with the most balance margin) or minimises the peak knee torque (``--objective
torque``), paper's body with the orthosis's mass, the paper's four-bar, by Nelder-Mead over
:class:`UprightGaitDesign`'s shape parameters (cycle time and stride fixed at the paper's 8 s and
780 mm), with penalties on, measured on a ``--grid-ms`` grid through every knot and event on
both sides (:func:`.gait_metrics.check_times`):

* the right knee's flexion over the whole stance, heel strike to toe-off (or with
  ``--knee-over loading`` to the other heel strike), above ``--knee-max``;
* the pinion speed above ``--rpm-max`` (the motor's 151.5 rpm less a margin; the grid's peak
  is a few rpm under the refined one);
* the four-bar's dead-point margin under ``--dead-min`` and any knee outside the rocker range;
* the DBM under ``--dbm-min`` (with the device; the monitor warns under 30 mm);
* the stance knee past 20 deg (pre-swing) carrying more than ``--preswing-share`` of the peak
  knee torque (a loaded bent knee is the crouch again);
* the trunk's swing with the step over ``--lean-amp-max`` or its lean over ``--lean-max``;
* the hip out of a leg's reach, the swing foot under 15 mm in mid-swing, a foot sliding or
  sinking in double support, and a landing foot off the floor.

The first four are weighted so that a degree, 10 rpm or 10 mm over a limit costs more than the
objective can gain. Prints each better design's figures and writes it as JSON (``--out``; feed
it back with ``--start``); the final numbers are measured again on the 1 ms grid by
``benchmarks/compare_gaits.py`` and ``test/test_gait_upright.py``. The defaults of
:class:`UprightGaitDesign`: ``--all --objective dbm --knee-over loading --knee-max 19.6
--dbm-min 40 --rpm-max 130`` from a start built by hand (see the module's docstring).
Run: ``.venv/bin/python benchmarks/design_upright_gait.py [--iters 800]`` (one process,
0.15-0.5 s a design).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.analysis import KNEE_COLUMNS, analyze_gait
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import body_with_device, device_parts, load_device
from orthosis_ros.core.gait import gait_from_mapping
from orthosis_ros.core.gait_design_upright import UprightGaitDesign, gait_mapping, step_plan
from orthosis_ros.core.gait_metrics import check_times
from orthosis_ros.core.rollover import evaluate_rollover

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
FIXED = ("cycle_time_s", "stride_length_m", "knot_dt_s", "notes", "hip_blend_delay_s")
#: the parameters searched by default (--all: every one but FIXED)
SEARCHED = ("double_support_fraction", "foot_flat_fraction", "heel_strike_deg", "toe_off_deg",
            "hip_x_strike_m", "hip_v_strike_m_s", "hip_x_toe_off_m", "hip_v_toe_off_m_s",
            "stance_knee_deg", "swing_timing", "hip_blend_s", "swing_knee_min_deg")
LIMITS = {"double_support_fraction": (0.06, 0.3), "foot_flat_fraction": (0.3, 0.95),
          "hip_mid_fraction": (0.3, 0.8), "swing_timing": (0.6, 2.0),
          "hip_blend_s": (0.3, 3.0)}


def names() -> list[str]:
    return [f.name for f in dataclasses.fields(UprightGaitDesign) if f.name not in FIXED]


def evaluate(body, use, mech, d: UprightGaitDesign, args, detail=False):
    """(objective, figures) of design ``d``; figures as a dict (deg, mm, rpm, N m)."""
    for k, (lo, hi) in LIMITS.items():
        if not lo <= getattr(d, k) <= hi:
            return 1e6, {"bounds": k}
    try:
        gait = gait_from_mapping(gait_mapping(body, d))
        t = check_times(gait, args.grid_ms * 1e-3)
        a = analyze_gait(use, gait, mech, t)
        _, info = evaluate_rollover(body, gait, np.array([0.0]))
        _, _, _, reach = step_plan(body, d, np.linspace(0, d.step_time_s, 400, endpoint=False))
    except (ValueError, FloatingPointError) as exc:
        return 1e6, {"error": str(exc)}
    s = a.samples
    f = s.cycle_fraction
    col = KNEE_COLUMNS["right"]
    knee = np.rad2deg(s.q[:, col])
    to_r = float(gait.events["right_toe_off"])
    # the whole stance (heel strike to toe-off) or loading and single support only (to the
    # other heel strike, the crouch measure)
    end = to_r if args.knee_over == "stance" else float(gait.events["left_heel_strike"])
    stance_knee = float(knee[f < end].max())
    # pre-swing: the stance knee past 20 deg must not carry load (a loaded bent knee is the
    # crouch again): the knee torque there at most --preswing-share of the peak
    bent = (f < to_r) & (knee > 20.0)
    tau_r = np.abs(a.knees["right"].knee_torque_nm)
    bent_nm = float(tau_r[bent].max()) if bent.any() else 0.0
    lo_deg, hi_deg = float(np.rad2deg(s.q[:, list(KNEE_COLUMNS.values())]).min()), float(
        np.rad2deg(s.q[:, list(KNEE_COLUMNS.values())]).max())
    peak = max(float(np.max(np.abs(a.knees[k].knee_torque_nm))) for k in a.knees)
    rpm = max(float(np.max(np.abs(a.knees[k].mechanism.pinion_speed_rad_s))) for k in a.knees)
    rpm = rpm * 60 / (2 * math.pi)
    valid = all(bool(np.all(a.knees[k].mechanism.valid)) for k in a.knees)
    dead = math.degrees(float(fb.dead_point_margin(mech, math.radians(lo_deg),
                                                   math.radians(hi_deg))))
    dbm = 1e3 * float(a.dbm_m.min())
    swing = (f > to_r + 0.2 * (1 - to_r)) & (f < 1 - 0.2 * (1 - to_r))
    pts = np.stack([a.kinematics.points[f"right_{p}"][:, 1] for p in ("heel", "mtp", "tip")])
    clear = 1e3 * float(pts[:, swing].min())
    slide = 1e3 * max(abs(info.front_slide_m[0]), abs(info.front_sink_m[0]))
    land = 1e3 * max(abs(h) for h in info.landing_height_m.values())
    stride = 1e3 * info.stride_length_m
    if not np.isfinite(rpm) or not valid:
        rpm = 1e3
    pen = 0.0
    # hinge penalties, linear plus quadratic (steep far from the limit, smooth near it)
    # (weights: a degree of knee or dead-point margin, 10 rpm or 10 mm of DBM over the limit
    # cost more than any torque the search can gain, so the limits hold at the optimum)
    for over, w in ((stance_knee - args.knee_max, 200.0), (rpm - args.rpm_max, 20.0),
                    (args.dead_min - dead, 200.0), (args.dbm_min - dbm, 20.0),
                    (bent_nm - args.preswing_share * peak, 20.0)):
        if over > 0:
            pen += w * (over + over * over)
    pen += 1e3 * max(0.0, reach - 0.995)
    pen += 10 * max(0.0, 15.0 - clear)
    pen += 10 * max(0.0, slide - 1.0) + 10 * max(0.0, land - 3.0)
    pen += 10 * max(0.0, abs(stride - 780.0) - 1.0)
    pen += 50 * max(0.0, 12.0 - lo_deg) + 50 * max(0.0, hi_deg - 52.0)
    # the trunk: its swing with the step and its largest forward lean held to walking's
    lean_amp = math.hypot(d.lean_cos_deg, d.lean_sin_deg)
    pen += 50 * max(0.0, lean_amp - args.lean_amp_max) + 50 * max(
        0.0, d.lean_deg + lean_amp - args.lean_max)
    fig = dict(peak_nm=peak, stance_knee_deg=stance_knee, rpm=rpm, dead_deg=dead, dbm_mm=dbm,
               reach=reach, clear_mm=clear, slide_mm=slide, land_mm=land, stride_mm=stride,
               knee_range=(lo_deg, hi_deg), valid=valid, preswing_nm=bent_nm,
               lean_range=(d.lean_deg - lean_amp, d.lean_deg + lean_amp))
    # the objective: the peak knee torque, or (--objective dbm) the DBM's shortfall from
    # 100 mm, so that among the designs that hold every limit the safest is found
    goal = peak if args.objective == "torque" else 100.0 - dbm
    return goal + pen, fig


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iters", type=int, default=800)
    p.add_argument("--grid-ms", type=float, default=10.0)
    p.add_argument("--knee-max", type=float, default=19.0)
    p.add_argument("--knee-over", choices=("stance", "loading"), default="stance",
                   help="where --knee-max holds: heel strike to toe-off, or to the other heel "
                        "strike")
    p.add_argument("--rpm-max", type=float, default=138.0)
    p.add_argument("--dead-min", type=float, default=2.5)
    p.add_argument("--dbm-min", type=float, default=38.0)
    p.add_argument("--lean-amp-max", type=float, default=6.0,
                   help="largest swing of the trunk's lean with the step, deg")
    p.add_argument("--lean-max", type=float, default=15.0,
                   help="largest forward lean of the trunk, deg")
    p.add_argument("--preswing-share", type=float, default=0.3,
                   help="largest knee torque in stance with the knee past 20 deg, as a share "
                        "of the peak")
    p.add_argument("--objective", choices=("torque", "dbm"), default="dbm",
                   help="minimise the peak knee torque, or maximise the minimum DBM (default)")
    p.add_argument("--start", type=str, default="", help="JSON of design keyword arguments")
    p.add_argument("--all", action="store_true", help="search every shape parameter")
    p.add_argument("--out", type=Path, default=Path("/tmp/upright_design.json"))
    args = p.parse_args()
    body = load_body(CONFIG / "body.yaml")
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    use = body_with_device(body, device_parts(load_device(CONFIG / "device.yaml"), body, mech))
    d0 = UprightGaitDesign(**(json.loads(Path(args.start).read_text()) if args.start else {}))
    keys = names() if args.all else list(SEARCHED)
    x0 = np.array([getattr(d0, k) for k in keys], dtype=float)
    scale = np.maximum(np.abs(x0) * 0.15, 0.01)
    best = {"f": math.inf}
    t0 = time.monotonic()

    def fun(z):
        d = dataclasses.replace(d0, **{k: float(v) for k, v in zip(keys, x0 + scale * z)})
        f, fig = evaluate(body, use, mech, d, args)
        if f < best["f"]:
            best.update(f=f, fig=fig, d={k: round(float(getattr(d, k)), 4) for k in names()})
            args.out.write_text(json.dumps(best["d"], indent=1))
            print(f"{time.monotonic() - t0:7.0f} s  f={f:8.3f}  {fig}", flush=True)
        return f

    fun(np.zeros_like(x0))
    # the starting simplex: each parameter moved by its scale (15 % of its value)
    simplex = np.vstack([np.zeros(len(keys)), np.eye(len(keys))])
    minimize(fun, np.zeros_like(x0), method="Nelder-Mead",
             options={"maxfev": args.iters, "xatol": 1e-3, "fatol": 1e-3, "adaptive": True,
                      "initial_simplex": simplex})
    print("best", json.dumps(best["d"]), best["fig"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
