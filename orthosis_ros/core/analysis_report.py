"""What ``orthosis analyze`` writes, computed from a :class:`.analysis.GaitAnalysis`: the
columns of ``trajectory.csv`` with their units (:func:`trajectory_table`), the resolved
parameters of ``model.yaml`` (:func:`model_mapping`, :func:`device_mapping`), the headline
numbers of ``summary.json`` (:func:`summarize`: peak torques, A.A.P. saving, pinion speed,
energy per cycle, DBM, with the paper's numbers, :data:`PAPER`), the stance knee's peak
flexion, and the spans where the four-bar cannot follow the gait, checked on a grid finer
than the samples (:func:`mechanism_limit_spans`).

Pure numpy, SI units (unit in every key); JSON/YAML-safe: NaN and infinity become None.
The command (:mod:`orthosis_ros.commands.analyze`) parses, loads, writes and prints.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import fourbar as fb
from .analysis import KNEE_COLUMNS, GaitAnalysis, analyze_gait
from .body import SEGMENTS, BodyModel
from .device import Part
from .gait import GaitSpec
from .kinematics import JOINTS
from .mechanism_limits import LimitSpan, limit_spans

__all__ = [
    "LIMIT_CHECK_SUBSTEPS",
    "SIDES",
    "TAU_JOINTS",
    "PAPER",
    "trajectory_columns",
    "column_units",
    "trajectory_table",
    "summarize",
    "stance_knee_peaks_deg",
    "peak_knee_nm",
    "model_mapping",
    "device_mapping",
    "mechanism_limit_spans",
]

SIDES: tuple[str, ...] = ("right", "left")
#: Joint torque columns of trajectory.csv, in this order (the chain's joints, then the toes).
TAU_JOINTS: tuple[str, ...] = (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "right_mtp", "left_mtp",
)
_RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
#: The mechanism's limits are checked on a grid this many times finer than the sample step, so
#: that a knee-angle peak between two samples is not missed.
LIMIT_CHECK_SUBSTEPS = 20

#: The paper's published numbers (§V-B, §V-C), for comparison in summary.json and the README.
PAPER: dict[str, Any] = {
    "max_abs_knee_torque_without_nmm": 118504.81,
    "max_abs_knee_torque_with_nmm": 10530.15,
    "max_torque_ratio": 10530.15 / 118504.81,
    "aap_saving_percent": 92.0,
    "max_dbm_flat_foot_mm": 125.19,
    "max_dbm_toe_only_mm": 91.05,
    "half_flat_foot_length_mm": 134.0,
    "toe_contact_length_mm": 106.81,
    "cycle_time_s": 8.0,
    "sample_dt_s": 0.04,
    "samples": 201,
    "stride_length_mm": 780.0,
    "note": (
        "Our default gait is not the paper's: its Figs 4-5 give the joint angles only as "
        "plots, without numbers, so config/gait_reduced.yaml is a reduced-range gait designed "
        "here on the paper's body, cycle time, step and stride. Peak torques therefore differ; "
        "the ratio and A.A.P. saving are the comparable numbers."
    ),
}


def trajectory_columns() -> list[str]:
    """The column names of ``trajectory.csv``, in order (units in :func:`column_units`)."""
    cols = ["t", "stance", "contact"]
    for seg in SEGMENTS:
        cols += [f"theta_{seg}", f"dtheta_{seg}", f"ddtheta_{seg}", f"com_x_{seg}",
                 f"com_y_{seg}"]
    cols += [f"tau_{j}" for j in TAU_JOINTS]
    for side in SIDES:
        cols += [f"power_{side}_knee", f"copper_loss_{side}_knee", f"electrical_{side}_knee",
                 f"pinion_angle_{side}", f"pinion_speed_{side}", f"pinion_torque_{side}",
                 f"transmission_angle_{side}", f"electrical_{side}_pinion"]
    cols += ["zmp_x", "dbm", "support_min_x", "support_max_x"]
    return cols


def column_units() -> dict[str, str]:
    """Unit of each ``trajectory.csv`` column (SI)."""
    prefix_units = {
        "theta_": "rad", "dtheta_": "rad/s", "ddtheta_": "rad/s^2", "com_": "m", "tau_": "N m",
        "power_": "W", "copper_loss_": "W", "electrical_": "W", "pinion_angle_": "rad",
        "pinion_speed_": "rad/s", "pinion_torque_": "N m", "transmission_angle_": "rad",
    }
    units = {"t": "s", "stance": "right|left", "contact": "flat_foot|toe_only|double"}
    for col in trajectory_columns()[3:]:
        units[col] = next((u for p, u in prefix_units.items() if col.startswith(p)), "m")
    return units


def trajectory_table(a: GaitAnalysis) -> dict[str, NDArray]:
    """Every column of ``trajectory.csv`` as an (N,) array, keyed and ordered by name."""
    kin = a.kinematics
    cols: dict[str, NDArray] = {
        "t": a.t,
        "stance": np.where(a.samples.stance_right, "right", "left"),
        "contact": a.samples.contact,
    }
    for i, seg in enumerate(SEGMENTS):
        com = kin.points[f"{seg}_com"]
        cols[f"theta_{seg}"] = kin.theta[:, i]
        cols[f"dtheta_{seg}"] = kin.omega[:, i]
        cols[f"ddtheta_{seg}"] = kin.alpha[:, i]
        cols[f"com_x_{seg}"] = com[:, 0]
        cols[f"com_y_{seg}"] = com[:, 1]
    for j in TAU_JOINTS:
        cols[f"tau_{j}"] = a.torque_nm[:, JOINTS.index(j)]
    n = a.t.size
    nan = np.full(n, np.nan)
    for side in SIDES:
        k = a.knees[side]
        m, g = k.mechanism, k.geared
        cols[f"power_{side}_knee"] = k.knee_power_w
        cols[f"copper_loss_{side}_knee"] = k.direct.copper_loss_w
        cols[f"electrical_{side}_knee"] = k.direct.electrical_w
        cols[f"pinion_angle_{side}"] = nan if m is None else m.pinion_angle_rad
        cols[f"pinion_speed_{side}"] = nan if m is None else m.pinion_speed_rad_s
        cols[f"pinion_torque_{side}"] = nan if m is None else m.pinion_torque_nm
        cols[f"transmission_angle_{side}"] = nan if m is None else m.transmission_angle_rad
        cols[f"electrical_{side}_pinion"] = nan if g is None else g.electrical_w
    cols["zmp_x"] = a.zmp_x_m
    cols["dbm"] = a.dbm_m
    cols["support_min_x"] = a.support_min_x_m
    cols["support_max_x"] = a.support_max_x_m
    assert list(cols) == trajectory_columns()
    return cols


def _integral(y: NDArray, t: NDArray) -> float:
    """Trapezoidal time integral, as the core's cumulative energies."""
    y = np.asarray(y, dtype=float)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _f(x: Any) -> float | None:
    """A JSON/YAML-safe float: None for NaN or infinity."""
    x = float(x)
    return x if math.isfinite(x) else None


def _nanmax_abs(x: NDArray) -> float:
    """max |x| over the finite entries; NaN (no warning) when there are none."""
    x = np.abs(np.asarray(x, dtype=float))
    finite = x[np.isfinite(x)]
    return float(finite.max()) if finite.size else math.nan


def _max_or_none(values: Any) -> float | None:
    known = [v for v in values if v is not None]
    return max(known) if known else None


def _deg(x: Any) -> float | None:
    v = _f(x)
    return None if v is None else math.degrees(v)


def _range(x: NDArray) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    if not np.any(np.isfinite(x)):
        return math.nan, math.nan
    return float(np.nanmin(x)), float(np.nanmax(x))


def _mechanism_si(mech: fb.FourBarDesign) -> dict[str, Any]:
    lo, hi = fb.rocker_range(mech)
    return {
        "fixed_link_s_m": _f(mech.fixed_link_s_m),
        "crank_p_m": _f(mech.crank_p_m),
        "coupler_q_m": _f(mech.coupler_q_m),
        "shank_link_l_m": _f(mech.shank_link_l_m),
        "mounting_angle_rad": _f(mech.mounting_angle_rad),
        "direction": int(mech.direction),
        "branch": int(mech.branch),
        "pinion_teeth": int(mech.pinion_teeth),
        "gear_ratio": _f(mech.gear_ratio),
        "crank_gear_teeth": int(mech.gear_teeth),
        "rocker_range_rad": [_f(lo), _f(hi)],
        "source": " ".join(mech.source.split()),
    }


def model_mapping(body: BodyModel, gait: GaitSpec, mech: fb.FourBarDesign, t: NDArray,
                  *, margin_m: float, copper_k: float, cycles: int,
                  paths: dict[str, Path]) -> dict[str, Any]:
    """The resolved parameters for ``model.yaml`` (SI, unit in every key)."""
    dt = float(t[1] - t[0]) if t.size > 1 else math.nan
    return {
        "configs": {name: str(p) for name, p in paths.items()},
        "body": body.to_mapping(),
        "gait": {
            "source": " ".join(gait.source.split()),
            "cycle_time_s": gait.cycle_time_s,
            "step_time_s": gait.half_cycle_s,
            "stride_length_m": gait.stride_length_m,
            "step_length_m": gait.step_length_m,
            "flat_foot_fraction": gait.flat_foot_fraction,
            "double_support_fraction": gait.double_support_fraction,
            "mirror_left": gait.left is None,
            "knot_count": int(np.asarray(gait.knot_time_s).size),
            "sample_dt_s": dt,
            "cycles": cycles,
            "samples": int(t.size),
        },
        "mechanism": _mechanism_si(mech),
        "analysis": {
            "stability_margin_m": margin_m,
            "copper_loss_k_w_per_nm2": copper_k,
        },
        "trajectory_units": column_units(),
    }


def summarize(a: GaitAnalysis, mech: fb.FourBarDesign, cycles: int = 1) -> dict[str, Any]:
    """The headline numbers of ``summary.json`` (per knee, overall, stability, paper)."""
    knees: dict[str, dict[str, Any]] = {}
    lo_avail, hi_avail = fb.rocker_range(mech)
    for side in SIDES:
        k = a.knees[side]
        m, s = k.mechanism, k.saving
        rocker_lo, rocker_hi = _range(m.rocker_angle_rad)
        mu_lo, mu_hi = _range(m.transmission_angle_rad)
        direct_j = k.direct.energy_j[-1] / cycles
        geared_j = k.geared.energy_j[-1] / cycles
        knees[side] = {
            "max_abs_torque_without_nm": _f(s.max_abs_without_nm),
            "max_abs_torque_without_nmm": _f(1e3 * s.max_abs_without_nm),
            "max_abs_torque_with_nm": _f(s.max_abs_with_nm),
            "max_abs_torque_with_nmm": _f(1e3 * s.max_abs_with_nm),
            "max_torque_ratio": _f(s.max_ratio),
            "aap_saving_percent": _f(s.aap_percent),
            "aap_samples_used": s.samples_used,
            "peak_pinion_speed_rpm": _f(_nanmax_abs(m.pinion_speed_rad_s) * _RAD_S_TO_RPM),
            "transmission_angle_min_deg": _deg(mu_lo),
            "transmission_angle_max_deg": _deg(mu_hi),
            "rocker_angle_used_deg": [_deg(rocker_lo), _deg(rocker_hi)],
            "mechanism_valid": bool(np.all(m.valid)),
            "invalid_samples": int(np.count_nonzero(~m.valid)),
            "energy_per_cycle_j": {
                "mechanical": _f(_integral(k.knee_power_w, a.t) / cycles),
                "direct": _f(direct_j),
                "direct_no_regen": _f(k.direct.energy_no_regen_j[-1] / cycles),
                "direct_copper_loss": _f(_integral(k.direct.copper_loss_w, a.t) / cycles),
                "geared": _f(geared_j),
                "geared_no_regen": _f(k.geared.energy_no_regen_j[-1] / cycles),
                "geared_copper_loss": _f(_integral(k.geared.copper_loss_w, a.t) / cycles),
            },
        }
    tau_without = np.concatenate([a.knees[s].knee_torque_nm for s in SIDES])
    tau_with = np.concatenate([a.knees[s].mechanism.pinion_torque_nm for s in SIDES])
    both = fb.torque_saving(tau_without, tau_with)
    used = [v for s in SIDES for v in knees[s]["rocker_angle_used_deg"]]
    mus = [knees[s][f"transmission_angle_{e}_deg"] for s in SIDES for e in ("min", "max")]
    energy_keys = knees["right"]["energy_per_cycle_j"].keys()
    overall = {
        "max_abs_torque_without_nm": _f(both.max_abs_without_nm),
        "max_abs_torque_without_nmm": _f(1e3 * both.max_abs_without_nm),
        "max_abs_torque_with_nm": _f(both.max_abs_with_nm),
        "max_abs_torque_with_nmm": _f(1e3 * both.max_abs_with_nm),
        "max_torque_ratio": _f(both.max_ratio),
        "aap_saving_percent": _f(both.aap_percent),
        "peak_pinion_speed_rpm": _max_or_none(knees[s]["peak_pinion_speed_rpm"]
                                              for s in SIDES),
        "transmission_angle_range_deg": [min(x for x in mus if x is not None),
                                         max(x for x in mus if x is not None)]
        if any(x is not None for x in mus) else [None, None],
        "rocker_angle_used_deg": [min(x for x in used if x is not None),
                                  max(x for x in used if x is not None)]
        if any(x is not None for x in used) else [None, None],
        "rocker_angle_available_deg": [_deg(lo_avail), _deg(hi_avail)],
        "mechanism_valid": all(knees[s]["mechanism_valid"] for s in SIDES),
        "energy_per_cycle_both_knees_j": {
            key: _f(sum(knees[s]["energy_per_cycle_j"][key] or math.nan for s in SIDES))
            for key in energy_keys
        },
    }
    i = int(np.argmin(a.dbm_m))
    stability = {
        "margin_mm": 1e3 * a.stability_margin_m,
        "min_dbm_mm": _f(1e3 * a.dbm_m[i]),
        "min_dbm_time_s": _f(a.t[i]),
        "min_dbm_contact": str(a.samples.contact[i]),
        "min_dbm_stance": "right" if a.samples.stance_right[i] else "left",
        "max_dbm_mm": _f(1e3 * np.max(a.dbm_m)),
        # the paper's §V-B gives the maximum DBM per contact phase (125.19 / 91.05 mm)
        "max_dbm_by_contact_mm": {
            c: _f(1e3 * np.max(a.dbm_m[a.samples.contact == c]))
            for c in ("flat_foot", "toe_only", "double") if np.any(a.samples.contact == c)
        },
        "stable": bool(np.all(a.stable)),
        "unstable_samples": int(np.count_nonzero(~a.stable)),
        "max_zmp_difference_grf_vs_motion_mm": _f(
            1e3 * np.max(np.abs(a.zmp_x_m - a.zmp_from_grf_x_m))
        ),
    }
    return {
        "samples": int(a.t.size),
        "cycles": cycles,
        "time_span_s": [_f(a.t[0]), _f(a.t[-1])],
        "knees": knees,
        "overall": overall,
        "stability": stability,
        "paper": PAPER,
    }


def device_mapping(parts: list[Part] | None, included: bool) -> dict[str, Any]:
    """The device's parts for ``model.yaml`` (one leg's and the HAT's; both legs carry one)."""
    if parts is None:
        return {"included": False, "parts": []}
    return {
        "included": included,
        "mass_kg": sum(p.mass_kg * (1 if p.segment == "hat" else 2) for p in parts),
        "parts_per_leg_and_hat": [
            {"name": p.name, "segment": p.segment, "mass_kg": p.mass_kg,
             "position_m": p.position_m, "inertia_kg_m2": p.inertia_kg_m2}
            for p in parts
        ],
    }


def stance_knee_peaks_deg(gait: GaitSpec, a: GaitAnalysis) -> dict[str, float]:
    """The right knee's peak flexion at the samples over its stance (heel strike to toe-off)
    and over loading and single support (heel strike to the other foot's heel strike), deg."""
    f = a.samples.cycle_fraction
    knee = np.rad2deg(a.samples.q[:, KNEE_COLUMNS["right"]])
    if gait.contact_model == "rollover":
        stance, loading = f < gait.events["right_toe_off"], f < gait.events["left_heel_strike"]
    else:  # the paper's contact: right stance is the first half cycle, landing flat
        stance, loading = f < 0.5, f < 0.5 * gait.double_support_fraction
    return {"stance_knee_peak_flexion_deg": float(knee[stance].max()),
            "loading_single_support_knee_peak_flexion_deg": float(knee[loading].max())}


def peak_knee_nm(a: GaitAnalysis) -> float:
    """The larger of the two knees' peak |knee torque| (N m)."""
    return max(float(np.max(np.abs(a.knees[s].knee_torque_nm))) for s in SIDES)


def mechanism_limit_spans(body: BodyModel, gait: GaitSpec, mech: fb.FourBarDesign, t: NDArray,
                          min_transmission_angle_rad: float) -> tuple[list[LimitSpan], float]:
    """Spans beyond the mechanism's limits, checked on a grid :data:`LIMIT_CHECK_SUBSTEPS`
    times finer than ``t`` (the kinematics only; the body's masses do not enter)."""
    dt = float(t[1] - t[0]) if t.size > 1 else gait.sample_dt_s
    fine_dt = dt / LIMIT_CHECK_SUBSTEPS
    fine = t[0] + np.arange(int(round((t[-1] - t[0]) / fine_dt)) + 1) * fine_dt
    q = analyze_gait(body, gait, None, fine).samples.q
    spans = [sp for side in SIDES for sp in limit_spans(
        mech, side, fine, q[:, KNEE_COLUMNS[side]], min_transmission_angle_rad)]
    spans.sort(key=lambda sp: (sp.start_s, sp.side, sp.limit))
    return spans, fine_dt
