"""Imported gait tables are interpolated by a periodic C2 cubic spline, whose accelerations are
those of the smooth curve the table samples (issue 10, item 8: the model's moments against a
measured trial).

Reference: a table that is itself a trigonometric polynomial of 5 harmonics, sampled every 2 %,
so the import's 6-harmonic Fourier fit reproduces it exactly and its rates and accelerations are
known in closed form. The paper's Akima spline through the same 200 knots is only C1: its
accelerations are off by rad/s^2 where the curvature changes sign, which the trunk-down
kinematics of the rollover model turn into HAT accelerations of m/s^2.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from orthosis_ros.core.gait import GaitSpec, joint_values, trunk_values
from orthosis_ros.core.gait_import import gait_from_table
from orthosis_ros.core.kinematics import JOINTS

T = 1.2  # s
#: column -> [(harmonic k, amplitude deg, phase rad)], plus a mean
CURVES = {
    "pelvis_tilt_deg": (3.0, [(1, 1.5, 0.2), (2, 1.0, -0.4)]),
    "hip_flexion_deg": (10.0, [(1, 20.0, 0.1), (2, 4.0, 0.8), (3, 2.0, -0.3)]),
    "knee_flexion_deg": (25.0, [(1, 18.0, -1.0), (2, 15.0, 0.5), (3, 5.0, 1.2),
                                (5, 1.5, 0.3)]),
    "ankle_dorsiflexion_deg": (0.0, [(1, 10.0, 0.4), (2, 8.0, -0.7), (3, 5.0, 0.2),
                                     (4, 2.5, 1.0), (5, 2.0, -0.5)]),
}


def closed_form(col: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle (rad), rate and acceleration of a column at times ``t`` (s)."""
    mean, terms = CURVES[col]
    y = np.full_like(t, mean)
    yd = np.zeros_like(t)
    ydd = np.zeros_like(t)
    for k, a, ph in terms:
        w = 2 * np.pi * k / T
        y += a * np.sin(w * t + ph)
        yd += a * w * np.cos(w * t + ph)
        ydd -= a * w * w * np.sin(w * t + ph)
    return np.deg2rad(y), np.deg2rad(yd), np.deg2rad(ydd)


@pytest.fixture(scope="module")
def table_gait() -> GaitSpec:
    pct = np.arange(0.0, 100.0, 2.0)
    samples = {"percent": pct.tolist()}
    for col in CURVES:
        samples[col] = np.rad2deg(closed_form(col, pct / 100 * T)[0]).tolist()
    data = {"cycle_time_s": T, "stride_length_mm": 1200.0, "stance_percent": 62.0,
            "pelvis_tilt_offset_deg": 0.0, "ankle_offset_deg": 0.0, "samples": samples}
    gait, _ = gait_from_table(data, where="closed form")
    return gait


def _times() -> np.ndarray:
    # off the knots and on them (every 6 ms), over two cycles
    return np.concatenate([np.linspace(0.0, 2 * T, 997, endpoint=False),
                           np.arange(400) * T / 200])


def test_imported_table_accelerations_are_the_curves(table_gait):
    assert table_gait.interpolation == "cubic"
    t = _times()
    q, qd, qdd = joint_values(table_gait, t)
    j = JOINTS.index("right_knee")
    y, yd, ydd = closed_form("knee_flexion_deg", t)
    assert np.abs(q[:, j] - y).max() < 1e-6  # rad
    assert np.abs(qd[:, j] - yd).max() < 1e-4  # rad/s
    assert np.abs(qdd[:, j] - ydd).max() < 0.1  # rad/s^2, of a 104 rad/s^2 range
    # the left knee is the right one half a cycle later
    yl, _, yddl = closed_form("knee_flexion_deg", t - T / 2)
    assert np.abs(q[:, JOINTS.index("left_knee")] - yl).max() < 1e-6
    assert np.abs(qdd[:, JOINTS.index("left_knee")] - yddl).max() < 0.1
    # the ankle has the highest harmonics; the trunk's lean too
    ja = JOINTS.index("right_ankle")
    assert np.abs(qdd[:, ja] - closed_form("ankle_dorsiflexion_deg", t)[2]).max() < 0.12
    lean = trunk_values(table_gait, t)
    assert np.abs(lean[2] - closed_form("pelvis_tilt_deg", t)[2]).max() < 0.002


def test_the_akima_spline_through_the_same_knots_is_off(table_gait):
    """The reference can fail: the paper's Akima spline through the same knots misses the
    knee's acceleration by 11.8 rad/s^2 (the cubic by 0.06)."""
    akima = dataclasses.replace(table_gait, interpolation="akima", splines={})
    t = _times()
    _, _, qdd = joint_values(akima, t)
    j = JOINTS.index("right_knee")
    assert np.abs(qdd[:, j] - closed_form("knee_flexion_deg", t)[2]).max() > 5.0


def test_accelerations_are_continuous_at_the_knots(table_gait):
    knots = np.asarray(table_gait.knot_time_s)[10:20]
    eps = 1e-7
    _, _, before = joint_values(table_gait, knots - eps)
    _, _, after = joint_values(table_gait, knots + eps)
    assert np.abs(after - before).max() < 1e-3  # rad/s^2 (Akima: jumps of rad/s^2)
    # and across the cycle's wrap-around
    _, _, a0 = joint_values(table_gait, np.array([T - eps, T + eps, 2 * T - eps]))
    assert np.abs(np.diff(a0, axis=0)).max() < 1e-3


def test_a_bad_interpolation_is_refused_by_name(table_gait):
    with pytest.raises(ValueError, match="gait.interpolation must be one of"):
        dataclasses.replace(table_gait, interpolation="linear", splines={})
