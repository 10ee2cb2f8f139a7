"""Report: the upright gait (config/gait_upright.yaml) against the crouch gait (gait_reduced.yaml).

For each gait on the paper's body (config/body.yaml), with and without the orthosis's own mass
(config/device.yaml), and the paper's four-bar (config/mechanism_paper.yaml), prints:

* the peak knee torque beside the paper's 118.5 N m;
* the stance knee's peak flexion, heel strike to toe-off, and over loading and single support
  only (heel strike to the other heel strike), on a 1 ms grid with every knot and event on both
  sides, plus the Taylor bound ``A h^2 / 8`` on what the grid can miss;
* the minimum DBM on the same grid against the controller's margin (config/controller.yaml);
* the knees' continuous range (:func:`.gait_extremes.knee_extremes`) and, over it, the four-bar's
  dead-point margin (:func:`.fourbar.dead_point_margin`) and transmission-angle range, against
  the optimiser's margins (config/optimizer.yaml);
* the pinion's peak torque and its peak speed between the samples
  (:func:`.gait_extremes.pinion_speed_peak`) against the motor and gearhead's limit.

Writes docs/figures/gait_upright_vs_reduced.png (joint angles, knee torque, DBM over the cycle).
Run: ``.venv/bin/python benchmarks/compare_gaits.py [--no-figure]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.analysis import KNEE_COLUMNS, GaitAnalysis
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import load_device
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.gait_metrics import GaitReport, report
from orthosis_ros.core.optimizer_config import load_optimizer_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
GAITS = {"crouch (gait_reduced.yaml)": CONFIG / "gait_reduced.yaml",
         "upright (gait_upright.yaml)": CONFIG / "gait_upright.yaml"}
PAPER_PEAK_KNEE_NM = 118.50481
FIGURE = ROOT / "docs" / "figures" / "gait_upright_vs_reduced.png"


def _figure(results: dict[str, tuple[GaitReport, GaitAnalysis]], margin_mm: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(5, 1, figsize=(8.5, 12), sharex=True)
    styles = {0: dict(color="tab:gray", ls="--"), 1: dict(color="tab:red", ls="-")}
    for n, (name, (rep, a)) in enumerate(results.items()):
        s, st = a.samples, styles[n]
        f = 100 * s.cycle_fraction
        order = np.argsort(f)
        for k, joint in enumerate(("hip", "knee", "ankle")):
            c = KNEE_COLUMNS["right"] + {"hip": 1, "knee": 0, "ankle": -1}[joint]
            ax[k].plot(f[order], np.rad2deg(s.q[order, c]), label=name, **st)
        ax[3].plot(f[order], a.knees["right"].knee_torque_nm[order],
                   label=f"{name}: peak |tau| {rep.peak_knee_nm:.1f} N m", **st)
        ax[4].plot(f[order], 1e3 * a.dbm_m[order],
                   label=f"{name}: min {rep.min_dbm_mm:.1f} mm", **st)
    ax[1].axhline(20.0, color="k", lw=0.8, ls=":", label="20 deg (stance target)")
    ax[3].axhline(PAPER_PEAK_KNEE_NM, color="k", lw=0.8, ls=":", label="paper's peak 118.5 N m")
    ax[3].axhline(-PAPER_PEAK_KNEE_NM, color="k", lw=0.8, ls=":")
    ax[4].axhline(margin_mm, color="k", lw=0.8, ls=":", label=f"margin {margin_mm:g} mm")
    ax[4].set_ylim(-50, 300)
    for k, lab in enumerate(("right hip flexion, deg", "right knee flexion, deg",
                             "right ankle dorsiflexion, deg", "right knee torque, N m",
                             "DBM, mm")):
        ax[k].set_ylabel(lab)
        ax[k].grid(alpha=0.3)
        ax[k].legend(fontsize=7, loc="best")
    ax[4].set_xlabel("% of the cycle from the right heel strike (8 s cycle, 780 mm stride)")
    fig.suptitle("Crouch gait (paper's flat-foot contact) vs upright gait (heel strike, "
                 "rollover)\n"
                 "paper's body with the orthosis's mass, 1 ms grid", fontsize=10)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=80)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-figure", action="store_true")
    args = parser.parse_args()
    body = load_body(CONFIG / "body.yaml")
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    ctrl = yaml.safe_load((CONFIG / "controller.yaml").read_text())
    margin_mm = 1e3 * float(_find(ctrl, "dbm_margin_m"))
    opt = yaml.safe_load((CONFIG / "optimizer.yaml").read_text())
    dead_deg = float(_find(opt, "dead_point_margin_deg"))
    mu_min = float(_find(opt, "min_transmission_angle_deg")) + float(
        _find(opt, "transmission_angle_margin_deg"))
    motor = load_optimizer_config(CONFIG / "optimizer.yaml")
    speed_rpm = motor.motor.pinion_speed_limit_rad_s * 60 / (2 * np.pi)
    held_rpm = motor.held_pinion_speed_rad_s * 60 / (2 * np.pi)
    results = {}
    for name, path in GAITS.items():
        rep, a = report(body, load_gait(path), mech, load_device(CONFIG / "device.yaml"))
        results[name] = (rep, a)
        print(f"\n{name}")
        print(f"  peak knee torque {rep.peak_knee_nm:.1f} N m with the orthosis's mass, "
              f"{rep.peak_knee_bare_nm:.1f} without (paper {PAPER_PEAK_KNEE_NM:.1f} N m)")
        print(f"  stance knee peak flexion {rep.stance_knee_peak_deg:.2f} deg heel strike to "
              f"toe-off, {rep.loading_knee_peak_deg:.2f} deg to the other heel strike (grid bound "
              f"{rep.knee_bound_deg:.1e} deg); target <= 20")
        print(f"  min DBM {rep.min_dbm_mm:.1f} mm at {rep.min_dbm_time_s:.3f} s "
              f"({rep.min_dbm_bare_mm:.1f} mm without the orthosis's mass); "
              f"margin {margin_mm:g} mm")
        print(f"  knee range {rep.knee_range_deg[0]:.2f}..{rep.knee_range_deg[1]:.2f} deg; "
              f"paper's four-bar: dead-point margin {rep.dead_point_margin_deg:.2f} deg (need >= "
              f"{dead_deg:g}), transmission angle {rep.transmission_deg[0]:.1f}.."
              f"{rep.transmission_deg[1]:.1f} deg (optimiser's floor {mu_min:g})")
        print(f"  pinion peak {rep.pinion_peak_nm:.2f} N m, {rep.pinion_peak_rpm:.1f} rpm "
              f"between the samples (bound +{rep.pinion_bound_rpm:.1e}); motor and gearhead "
              f"{speed_rpm:.1f} rpm, held at {held_rpm:.1f} (optimiser's margin)")
    if not args.no_figure:
        _figure(results, margin_mm)
        print(f"\nwrote {FIGURE.relative_to(ROOT)}")
    return 0


def _find(tree, key: str):
    """The first value of ``key`` anywhere in a nested mapping."""
    if isinstance(tree, dict):
        if key in tree:
            return tree[key]
        for v in tree.values():
            r = _find(v, key)
            if r is not None:
                return r
    return None


if __name__ == "__main__":
    raise SystemExit(main())
