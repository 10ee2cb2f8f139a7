"""The independent check of one four-bar design on a fine grid of the continuous gait
(:func:`verify_design`): what ``orthosis optimize`` reports of the design file it wrote.

The GA holds the transmission angle and the pinion speed at its evaluation points with
margins (:mod:`orthosis_ros.core.optimizer`); here the design is analysed again with
:func:`orthosis_ros.core.fourbar.analyze` (not the GA's closed form) on a 1 ms grid through
every knot and phase switch plus the knees' continuous extremes, against the limits
themselves, which shows by how much the margins cover the gap between points. The name stays
importable from :mod:`orthosis_ros.core.optimizer`.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.body import BodyModel
from orthosis_ros.core.design_points import knee_trajectories
from orthosis_ros.core.gait import GaitSpec
from orthosis_ros.core.gait_extremes import check_grid
from orthosis_ros.core.optimizer_config import _DEAD_POINT_TOLERANCE_RAD, OptimizerConfig

__all__ = ["verify_design"]


def verify_design(design: fb.FourBarDesign, body: BodyModel, gait: GaitSpec,
                  config: OptimizerConfig, dt_s: Optional[float] = None) -> dict[str, Any]:
    """Independent check of one design on a fine grid of the continuous gait.

    The design is analysed with :func:`orthosis_ros.core.fourbar.analyze` (not the GA's
    closed form) on :func:`orthosis_ros.core.gait_extremes.check_grid` (``dt_s``, default
    ``config.check_dt_s``: a uniform grid through every knot and both sides of every phase
    switch) plus the continuous extremes of the knees, and compared with the limits.

    Parameters
    ----------
    design : FourBarDesign
        One design (SI).
    body, gait, config
    dt_s : float, optional
        Grid step [s].

    Returns
    -------
    dict
        ``grid_dt_s``, ``points``; ``dead_point_margin_deg`` (least distance of the rocker from
        a dead point over the knee's continuous range) and ``rocker_used_deg`` /
        ``rocker_dead_points_deg``; ``transmission_angle_range_deg``;
        ``max_pinion_speed_rpm`` on the points and ``max_pinion_speed_bound_rpm``, that plus
        ``h / 2`` times the largest pinion acceleration on the grid (how far the speed can rise
        between two points ``h`` apart); ``max_stance_pinion_torque_nm``, ``rms_pinion_torque_nm``;
        per check, whether it holds with its margin (``holds_with_margin``) and at the limit
        (``holds_at_limit``); ``ok``: every check holds with its margin and the speed bound is
        within the limit.
    """
    dt = config.check_dt_s if dt_s is None else float(dt_s)
    traj = knee_trajectories(body, gait, t=check_grid(gait, dt), extremes_dt_s=dt)
    kin = fb.analyze(design, traj.knee_angle_rad, traj.knee_velocity_rad_s,
                     traj.knee_acceleration_rad_s2, traj.knee_torque_nm)
    rpm = 30.0 / np.pi
    assembled = bool(np.all(kin.valid))
    margin = float(fb.dead_point_margin(design, *traj.knee_range_rad))
    lower, upper = fb.dead_points(design.fixed_link_s_m, design.crank_p_m, design.coupler_q_m,
                                  design.shank_link_l_m)
    alpha = design.mounting_angle_rad + design.direction * np.asarray(traj.knee_range_rad)
    speed = np.abs(kin.pinion_speed_rad_s)
    acc = np.abs(kin.pinion_acceleration_rad_s2)
    grid = np.sort(np.unique(np.round(traj.t_s[~traj.extremum], 9)))
    h = float(np.max(np.diff(np.concatenate([grid, [grid[0] + gait.cycle_time_s]]))))
    with np.errstate(invalid="ignore"):
        max_speed = float(np.max(speed)) if assembled else float("nan")
        bound = max_speed + 0.5 * h * float(np.max(acc)) if assembled else float("nan")
        mu = kin.transmission_angle_rad
        mu_lo = float(np.nanmin(mu)) if assembled else float("nan")
        mu_hi = float(np.nanmax(mu)) if assembled else float("nan")
        tau = np.abs(kin.pinion_torque_nm)
        stance_max = float(np.max(tau[traj.stance])) if assembled else float("nan")
        tau_max = float(np.max(tau)) if assembled else float("nan")
        rms = float(np.sqrt(np.sum(tau * tau * traj.weight))) if assembled else float("nan")
    limit = config.motor.pinion_speed_limit_rad_s
    mu_min = config.min_transmission_angle_rad
    mu_held = config.held_min_transmission_angle_rad
    worst_mu = min(mu_lo, np.pi - mu_hi)
    checks = {
        "dead_point": {"holds_with_margin": bool(margin >= config.dead_point_margin_rad
                                                 - _DEAD_POINT_TOLERANCE_RAD),
                       "holds_at_limit": bool(margin > _DEAD_POINT_TOLERANCE_RAD)},
        "transmission_angle": {"holds_with_margin": bool(worst_mu >= mu_held),
                               "holds_at_limit": bool(worst_mu >= mu_min)},
        "pinion_speed": {"holds_with_margin": bool(max_speed <= config.held_pinion_speed_rad_s),
                         "holds_at_limit": bool(bound <= limit)},
        "pinion_torque_rms": {
            "holds_with_margin": bool(rms <= config.motor.pinion_rms_torque_limit_nm),
            "holds_at_limit": bool(rms <= config.motor.pinion_rms_torque_limit_nm)},
    }
    return {
        "grid_dt_s": dt,
        "points": int(traj.t_s.size),
        "assembled_at_every_point": assembled,
        "knee_range_deg": [float(np.rad2deg(v)) for v in traj.knee_range_rad],
        "rocker_used_deg": [float(np.rad2deg(v)) for v in np.sort(alpha)],
        "rocker_dead_points_deg": [float(np.rad2deg(lower)), float(np.rad2deg(upper))],
        "dead_point_margin_deg": float(np.rad2deg(margin)),
        "required_dead_point_margin_deg": float(np.rad2deg(config.dead_point_margin_rad)),
        "transmission_angle_range_deg": [float(np.rad2deg(mu_lo)), float(np.rad2deg(mu_hi))],
        "required_transmission_angle_deg": [float(np.rad2deg(mu_held)),
                                            float(180.0 - np.rad2deg(mu_held))],
        "max_pinion_speed_rpm": max_speed * rpm,
        "max_pinion_speed_bound_rpm": bound * rpm,
        "held_pinion_speed_rpm": config.held_pinion_speed_rad_s * rpm,
        "pinion_speed_limit_rpm": limit * rpm,
        "max_stance_pinion_torque_nm": stance_max,
        "max_pinion_torque_nm": tau_max,
        "rms_pinion_torque_nm": rms,
        "checks": checks,
        "ok": bool(assembled and all(c["holds_with_margin"] and c["holds_at_limit"]
                                     for c in checks.values())),
    }
