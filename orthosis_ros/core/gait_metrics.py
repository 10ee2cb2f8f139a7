"""Figures of merit of a gait, measured between its samples (issue 10 item 6).

:func:`report` measures, on a 1 ms grid with every knot and contact event on both sides
(:func:`check_times`): the peak knee torque with and without the orthosis's mass, the stance
knee's peak flexion (heel strike to toe-off, and over loading and single support, heel strike to
the other heel strike: the crouch measure) with the Taylor bound ``A h^2 / 8`` on what the grid
can miss, the minimum DBM, the knees' continuous range (:func:`.gait_extremes.knee_extremes`)
and over it the four-bar's dead-point margin and transmission-angle range, and the pinion's peak
torque and speed. ``benchmarks/compare_gaits.py`` prints it for the crouch and upright gaits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import fourbar as fb
from .analysis import KNEE_COLUMNS, GaitAnalysis, analyze_gait
from .body import BodyModel
from .device import DeviceSpec, body_with_device, device_parts
from .gait import GaitSpec
from .gait_extremes import check_grid, event_times, knee_extremes

__all__ = ["GRID_DT_S", "GaitReport", "event_times", "check_times", "stance_masks", "report"]

#: Step of the check grid, s.
GRID_DT_S = 1e-3


@dataclass(frozen=True)
class GaitReport:
    """What :func:`report` measured on one gait (SI but angles in degrees, lengths in mm)."""

    peak_knee_nm: float
    peak_knee_bare_nm: float
    stance_knee_peak_deg: float
    loading_knee_peak_deg: float
    knee_bound_deg: float
    min_dbm_mm: float
    min_dbm_bare_mm: float
    min_dbm_time_s: float
    knee_range_deg: tuple[float, float]
    dead_point_margin_deg: float
    transmission_deg: tuple[float, float]
    pinion_peak_nm: float
    pinion_peak_rpm: float


def check_times(gait: GaitSpec, dt_s: float = GRID_DT_S) -> np.ndarray:
    """The fine grid of the figures: :func:`.gait_extremes.check_grid` at ``dt_s`` (a uniform
    grid, every knot of both legs and both sides of every event of :func:`event_times`)."""
    return check_grid(gait, dt_s)


def stance_masks(gait: GaitSpec, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right stance (heel strike to toe-off) and right loading and single support (heel strike
    to the other heel strike), as masks over the cycle fractions ``f``."""
    if gait.contact_model == "rollover":
        return f < float(gait.events["right_toe_off"]), f < float(gait.events["left_heel_strike"])
    # paper contact: right stance is the first half cycle (its own toe-only and double included)
    return f < 0.5, f < 0.5 * gait.double_support_fraction


def report(body: BodyModel, gait: GaitSpec, mech: fb.FourBarDesign,
           device: DeviceSpec | None = None) -> tuple[GaitReport, GaitAnalysis]:
    """Measure one gait on ``body`` with ``device``'s parts folded in (and without them).

    Returns the figures and the analysis on the fine grid (:func:`check_times`) with the device.
    Without ``device`` both analyses are of the bare body.
    """
    bare = body
    use = bare if device is None else body_with_device(bare, device_parts(device, bare, mech))
    t = check_times(gait)
    a = analyze_gait(use, gait, mech, t)
    b = analyze_gait(bare, gait, None, t)
    s = a.samples
    col = KNEE_COLUMNS["right"]
    knee = np.rad2deg(s.q[:, col])
    stance, loading = stance_masks(gait, s.cycle_fraction)
    acc = np.rad2deg(np.max(np.abs(s.qdd[:, col])))
    ext = knee_extremes(use, gait, GRID_DT_S)
    lo, hi = ext.angle_range_rad
    alpha = mech.mounting_angle_rad + mech.direction * np.linspace(lo, hi, 2001)
    mu = np.rad2deg(fb.position(mech, alpha).transmission_angle_rad)
    mu = np.minimum(mu, 180.0 - mu)  # distance from the line-up, as the optimiser checks it
    pin_t = max(np.nanmax(np.abs(a.knees[k].mechanism.pinion_torque_nm)) for k in a.knees)
    pin_w = max(np.nanmax(np.abs(a.knees[k].mechanism.pinion_speed_rad_s)) for k in a.knees)
    i = int(np.argmin(a.dbm_m))
    rep = GaitReport(
        peak_knee_nm=max(float(np.max(np.abs(a.knees[k].knee_torque_nm))) for k in a.knees),
        peak_knee_bare_nm=max(float(np.max(np.abs(b.knees[k].knee_torque_nm))) for k in b.knees),
        stance_knee_peak_deg=float(knee[stance].max()),
        loading_knee_peak_deg=float(knee[loading].max()),
        knee_bound_deg=float(acc * GRID_DT_S**2 / 8),
        min_dbm_mm=1e3 * float(a.dbm_m[i]),
        min_dbm_bare_mm=1e3 * float(b.dbm_m.min()),
        min_dbm_time_s=float(t[i]),
        knee_range_deg=(math.degrees(lo), math.degrees(hi)),
        dead_point_margin_deg=math.degrees(float(fb.dead_point_margin(mech, lo, hi))),
        transmission_deg=(float(np.nanmin(mu)), float(np.nanmax(mu))),
        pinion_peak_nm=float(pin_t),
        pinion_peak_rpm=float(pin_w * 60 / (2 * math.pi)),
    )
    return rep, a
