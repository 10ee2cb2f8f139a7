"""The model's joint moments against measured ones from a gait lab (issue 10, item 8).

A lab reports internal sagittal moments per kg body mass, extensor (hip, knee) and plantarflexor
(ankle) positive. The model's joint torque is the generalised force conjugate to the joint angle
(flexion, dorsiflexion positive, see :mod:`.kinematics`), so the lab's moment is ``-tau / m``.

Two kinds of measured data are compared:

* a normalised table of mean angles and moments (:func:`compare_moments`);
* one trial of marker positions and force-plate loads (:class:`LabTrial`), whose moments this
  module computes itself by Newton-Euler from the foot up with the measured ground reaction
  (:func:`bottom_up_moments`, Winter's method and segment table), as an independent reference
  beside the moments the data's publisher computed (:func:`compare_trial`). The bottom-up
  moments need only the measured leg and the measured load; the model's need the whole body's
  motion, since it computes the ground reaction from it (its contact is prescribed).

:mod:`.foot_loads` sits between the two: the ground load on each foot, the model's and the
trial's, and the same Newton-Euler on the model's own leg loaded by either.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, filtfilt

from .analysis import analyze_gait
from .body import BodyModel
from .gait import GaitSpec
from .kinematics import JOINTS

__all__ = [
    "MEASURED_COLUMNS",
    "JointComparison",
    "load_measured_moments",
    "compare_moments",
    "WINTER_LEG",
    "TRIAL_MARKERS",
    "LabTrial",
    "load_lab_trial",
    "load_published_trial_moments",
    "filtered_derivatives",
    "bottom_up_moments",
    "trial_events",
    "trial_gait_table",
    "stride_average",
    "compare_trial",
]

#: joint -> column of the measured table (N m/kg, lab sign)
MEASURED_COLUMNS = {
    "hip": "hip_extensor_nm_per_kg",
    "knee": "knee_extensor_nm_per_kg",
    "ankle": "ankle_plantarflexor_nm_per_kg",
}


@dataclass(frozen=True)
class JointComparison:
    """One joint's model and measured moment over the cycle (N m/kg, lab sign)."""

    joint: str
    percent: NDArray[np.float64]
    model_nm_per_kg: NDArray[np.float64]
    measured_nm_per_kg: NDArray[np.float64]
    correlation: float  # Pearson, whole cycle
    correlation_single_support: float  # right single support only
    stance_peak_model: float  # largest stance value (heel strike to toe-off), N m/kg
    stance_peak_measured: float

    @property
    def stance_peak_error(self) -> float:
        """(model - measured) / measured of the stance peak."""
        return (self.stance_peak_model - self.stance_peak_measured) / self.stance_peak_measured


def load_measured_moments(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Columns of a measured-moment CSV (``percent`` and :data:`MEASURED_COLUMNS`)."""
    path = Path(path)
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines()
             if ln.strip() and not ln.startswith("#")]
    rows = list(csv.DictReader(lines))
    need = {"percent", *MEASURED_COLUMNS.values()}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path}: needs columns {sorted(need)}")
    return {c: np.array([float(r[c]) for r in rows]) for c in need}


def compare_moments(body: BodyModel, gait: GaitSpec, measured: dict[str, NDArray],
                    samples: int = 200) -> dict[str, JointComparison]:
    """The right leg's hip, knee and ankle moments of the model against the measured curves.

    The model is evaluated at ``samples`` points over the cycle (from the right heel strike)
    and compared at the measured table's percentages.
    """
    T = gait.cycle_time_s
    t = np.arange(samples) * T / samples
    a = analyze_gait(body, gait, t=t)
    mass = body.total_mass_kg
    pct = np.asarray(measured["percent"], dtype=float)
    g = a.samples
    single = ~g.double_support & g.stance_right
    stance_end = 100.0 * gait.stance_fraction
    ss_lo, ss_hi = 100.0 * np.array([t[single].min(), t[single].max()]) / T
    out = {}
    for joint, col in MEASURED_COLUMNS.items():
        model = -a.torque_nm[:, JOINTS.index(f"right_{joint}")] / mass
        x = 100.0 * t / T
        m_at = np.interp(pct, np.concatenate([x, [100.0]]), np.concatenate([model, model[:1]]))
        ref = np.asarray(measured[col], dtype=float)
        stance = pct <= stance_end
        ss = (pct >= ss_lo) & (pct <= ss_hi)
        out[joint] = JointComparison(
            joint=joint,
            percent=pct,
            model_nm_per_kg=m_at,
            measured_nm_per_kg=ref,
            correlation=float(np.corrcoef(m_at, ref)[0, 1]),
            correlation_single_support=float(np.corrcoef(m_at[ss], ref[ss])[0, 1]),
            stance_peak_model=float(m_at[stance].max()),
            stance_peak_measured=float(ref[stance].max()),
        )
    return out


# ---------------------------------------------------------------------------------------------
# One measured trial: markers and force plate, and our own bottom-up inverse dynamics


#: Winter (2009, Biomechanics and Motor Control of Human Movement, 4th ed., Table 4.1), the
#: leg's segments between markers: (proximal marker, distal marker, mass fraction of the body,
#: COM from the proximal marker as a fraction of the length, radius of gyration about the COM
#: as a fraction of the length). The foot's axis is the heel-to-5th-metatarsal line.
WINTER_LEG: dict[str, tuple[str, str, float, float, float]] = {
    "thigh": ("hip", "knee", 0.100, 0.433, 0.323),
    "shank": ("knee", "ankle", 0.0465, 0.433, 0.302),
    "foot": ("heel", "mtp", 0.0145, 0.500, 0.475),
}
#: marker role -> column prefix in a trial CSV (Plug-in-Gait-like names of the right side)
TRIAL_MARKERS: dict[str, str] = {
    "shoulder": "RSHO", "hip": "RGTRO", "knee": "RLEK", "ankle": "RLM", "heel": "RHEE",
    "mtp": "RMT5",
}
#: joint -> (marker at the joint, the segments distal to it)
_DISTAL = {"ankle": ("ankle", ("foot",)), "knee": ("knee", ("foot", "shank")),
           "hip": ("hip", ("foot", "shank", "thigh"))}
#: a force-plate vertical force above this is contact, N
CONTACT_THRESHOLD_N = 20.0
#: Winter's correction of the cutoff for a dual-pass (zero-lag) 2nd-order Butterworth filter
_DUAL_PASS = 0.802


@dataclass(frozen=True)
class LabTrial:
    """A sagittal trial of one leg (SI): x forward, y up, the floor at y = 0.

    ``markers`` role (see :data:`TRIAL_MARKERS`) -> (N, 2) positions, m, gaps filled linearly;
    ``load`` (N, 3): the force plate's Fx, Fy (N) on the foot and Mz (N m) about the origin.
    """

    time_s: NDArray[np.float64]
    markers: dict[str, NDArray[np.float64]]
    load: NDArray[np.float64]
    body_mass_kg: float
    source: str


def _header(lines: list[str]) -> dict[str, str]:
    out = {}
    for ln in lines:
        if ln.startswith("#") and ":" in ln:
            k, v = ln[1:].split(":", 1)
            out[k.strip()] = v.strip()
    return out


def load_lab_trial(path: str | Path) -> LabTrial:
    """A trial CSV: ``time_s``, ``<marker>_x_m``/``_y_m`` for :data:`TRIAL_MARKERS`,
    ``fp_fx_n``, ``fp_fy_n``, ``fp_mz_nm``; ``# body_mass_kg: ...`` in the header.

    Empty marker cells are gaps, filled by linear interpolation in time (at most 5 samples
    per marker; more is refused). Raises ``ValueError`` naming the file and what is wrong.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8").splitlines()
    head = _header(text)
    if "body_mass_kg" not in head:
        raise ValueError(f"{path}: needs a '# body_mass_kg: <kg>' header line")
    mass = float(head["body_mass_kg"])
    if not 10.0 <= mass <= 300.0:
        raise ValueError(f"{path}: body_mass_kg must lie in 10..300, got {mass}")
    rows = list(csv.DictReader([ln for ln in text if ln.strip() and not ln.startswith("#")]))
    need = ["time_s", "fp_fx_n", "fp_fy_n", "fp_mz_nm"] + [
        f"{m}_{a}_m" for m in TRIAL_MARKERS.values() for a in "xy"]
    if not rows or not set(need) <= set(rows[0]):
        missing = sorted(set(need) - set(rows[0] if rows else ()))
        raise ValueError(f"{path}: missing column(s) {missing}")

    def col(name: str) -> NDArray:
        return np.array([float(r[name]) if r[name].strip() else np.nan for r in rows])

    t = col("time_s")
    if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError(f"{path}: time_s must be finite and strictly increasing")
    markers = {}
    for role, name in TRIAL_MARKERS.items():
        xy = np.stack([col(f"{name}_x_m"), col(f"{name}_y_m")], axis=1)
        ok = np.all(np.isfinite(xy), axis=1)
        if (~ok).sum() > 5 or ok.sum() < 2:
            raise ValueError(f"{path}: marker {name} has {(~ok).sum()} missing samples (at "
                             "most 5 are filled)")
        markers[role] = np.stack([np.interp(t, t[ok], xy[ok, k]) for k in range(2)], axis=1)
    load = np.stack([col("fp_fx_n"), col("fp_fy_n"), col("fp_mz_nm")], axis=1)
    if not np.all(np.isfinite(load)):
        raise ValueError(f"{path}: the force plate columns must not have gaps")
    return LabTrial(t, markers, load, mass, str(path.name))


def load_published_trial_moments(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Moments a trial's publisher computed (``time_s``, ``hip_flexor_nm_per_kg``,
    ``knee_flexor_nm_per_kg``, ``ankle_plantarflexor_nm_per_kg``), returned in the lab sign of
    :data:`MEASURED_COLUMNS` (hip and knee extensor, ankle plantarflexor positive) plus
    ``time_s``."""
    path = Path(path)
    rows = list(csv.DictReader([ln for ln in path.read_text(encoding="utf-8").splitlines()
                                if ln.strip() and not ln.startswith("#")]))
    need = {"time_s", "hip_flexor_nm_per_kg", "knee_flexor_nm_per_kg",
            "ankle_plantarflexor_nm_per_kg"}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path}: needs columns {sorted(need)}")
    c = {k: np.array([float(r[k]) for r in rows]) for k in need}
    return {"time_s": c["time_s"], "hip": -c["hip_flexor_nm_per_kg"],
            "knee": -c["knee_flexor_nm_per_kg"], "ankle": c["ankle_plantarflexor_nm_per_kg"]}


def filtered_derivatives(t: NDArray, x: NDArray, cutoff_hz: float
                         ) -> tuple[NDArray, NDArray, NDArray]:
    """Zero-lag low-pass (2nd-order Butterworth, both directions, cutoff corrected by 0.802)
    of ``x`` (N, ...) sampled uniformly at ``t`` (s), and its first two time derivatives
    (central differences)."""
    dt = float(np.mean(np.diff(t)))
    if np.max(np.abs(np.diff(t) - dt)) > 1e-6 * max(dt, 1.0):
        raise ValueError("filtered_derivatives needs uniformly sampled times")
    b, a = butter(2, cutoff_hz / _DUAL_PASS / (0.5 / dt))
    y = filtfilt(b, a, x, axis=0)
    yd = np.gradient(y, t, axis=0)
    return y, yd, np.gradient(yd, t, axis=0)


def _cross(r: NDArray, f: NDArray) -> NDArray:
    return r[..., 0] * f[..., 1] - r[..., 1] * f[..., 0]


def bottom_up_moments(trial: LabTrial, cutoff_hz: float = 6.0, gravity_m_s2: float = 9.81,
                      segments: Mapping[str, tuple[str, str, float, float, float]] = WINTER_LEG,
                      ) -> dict[str, NDArray[np.float64]]:
    """Internal hip, knee and ankle moments of the trial's leg from the foot up (N m/kg, lab
    sign: hip and knee extensor, ankle plantarflexor positive), shape (N,) each.

    For a joint J with the distal segments i (masses m_i, COMs c_i, inertias I_i), Newton-Euler
    of the distal part about J gives the moment the proximal segment applies to it,

        M_J = sum_i [(c_i - J) x m_i (c_i'' - g) + I_i alpha_i] - (M_O - J x F),

    with the measured load F, M_O (about the origin) on the foot. Counter-clockwise positive
    (x forward, y up): for the hip and the ankle that is flexion and dorsiflexion of the distal
    segment, for the knee extension. Markers and load are low-passed at the same cutoff
    (:func:`filtered_derivatives`); segment lengths are each segment's mean marker distance.
    """
    t = trial.time_s
    pos, _, acc = {}, {}, {}
    for role, xy in trial.markers.items():
        pos[role], _, acc[role] = filtered_derivatives(t, xy, cutoff_hz)
    load, _, _ = filtered_derivatives(t, trial.load, cutoff_hz)
    M = trial.body_mass_kg
    g = np.array([0.0, -gravity_m_s2])
    seg = {}
    for name, (p, d, mfrac, com, k) in segments.items():
        r = pos[d] - pos[p]
        length = float(np.mean(np.linalg.norm(r, axis=1)))
        theta = np.unwrap(np.arctan2(r[:, 1], r[:, 0]))
        _, _, alpha = filtered_derivatives(t, theta, cutoff_hz)
        seg[name] = (mfrac * M, pos[p] + com * r, acc[p] + com * (acc[d] - acc[p]),
                     mfrac * M * (k * length) ** 2 * alpha)
    out = {}
    sign = {"hip": -1.0, "knee": 1.0, "ankle": -1.0}  # CCW -> lab sign
    for joint, (marker, distal) in _DISTAL.items():
        J = pos[marker]
        m_j = -(load[:, 2] - _cross(J, load[:, :2]))
        for name in distal:
            m, c, cdd, i_alpha = seg[name]
            m_j = m_j + _cross(c - J, m * (cdd - g)) + i_alpha
        out[joint] = sign[joint] * m_j / M
    return out


def trial_events(trial: LabTrial, threshold_n: float = CONTACT_THRESHOLD_N
                 ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Sample indices of the measured foot's heel strikes and toe-offs (vertical load crossing
    ``threshold_n`` upward and downward)."""
    on = trial.load[:, 1] > threshold_n
    return (np.flatnonzero(~on[:-1] & on[1:]) + 1, np.flatnonzero(on[:-1] & ~on[1:]) + 1)


def stride_average(t: NDArray, x: NDArray, heel_strikes: NDArray, percent: NDArray) -> NDArray:
    """Mean of ``x`` over the complete strides between successive heel strikes (sample indices),
    each resampled at ``percent`` (0-100) of its own duration."""
    curves = [np.interp(t[a] + percent / 100.0 * (t[b] - t[a]), t, x)
              for a, b in zip(heel_strikes[:-1], heel_strikes[1:])]
    if not curves:
        raise ValueError("the trial needs two heel strikes of the measured foot")
    return np.mean(curves, axis=0)


def trial_gait_table(trial: LabTrial, percent: NDArray | None = None, cutoff_hz: float = 6.0,
                     *, both_legs: bool = False, harmonics: int | None = None
                     ) -> tuple[dict[str, Any], dict[str, float]]:
    """A normalised gait table (for :func:`.gait_import.gait_from_table`) of the trial's mean
    stride, and what was measured for it.

    The trunk (shoulder over hip marker) leans forward by ``pelvis_tilt_deg`` (offset 0: the
    model's HAT takes the measured trunk's orientation); hip flexion is the thigh's relative to
    it; the ankle angle is the foot axis's pitch minus the shank's. The other leg mirrors the
    measured one half a cycle later. Stride length: the belt speed (the ankle marker's backward
    speed in mid-stance) times the cycle time. Info: ``cycle_time_s``, ``stance_percent``,
    ``stride_length_m``, ``leg_length_m`` (hip to knee to ankle marker), ``height_m`` (from it by
    Winter's proportions: greater trochanter 0.530 H, ankle 0.039 H above the floor).

    ``both_legs``: write ``right_``/``left_`` columns in which the other leg takes the measured
    thigh's *orientation* half a cycle later (its hip angle is that thigh angle plus the trunk's
    lean at the time), instead of the measured hip angle half a cycle later (the default, the
    one-sided table of test/data). The trunk line here runs from the shoulder to the greater
    trochanter marker, which rides on the femur: it swings with the thigh at the stride
    frequency (2.9 deg on the trial), and mirroring the hip angle relative to it tilts the other
    thigh by twice that swing, so the other foot lands 35 mm into the floor. ``harmonics``: put
    that many Fourier harmonics into the table (:func:`.gait_import.gait_from_table`'s low-pass;
    ``None`` leaves its default).
    """
    pct = np.linspace(0.0, 100.0, 51) if percent is None else np.asarray(percent, float)
    t = trial.time_s
    pos, vel = {}, {}
    for role, xy in trial.markers.items():
        pos[role], vel[role], _ = filtered_derivatives(t, xy, cutoff_hz)
    hs, to = trial_events(trial)
    to = np.array([next(i for i in to if i > a) for a in hs[:-1]])

    def down(a: str, b: str) -> NDArray:  # a limb's angle from straight down, distal end forward
        r = pos[b] - pos[a]
        return np.arctan2(r[:, 0], -r[:, 1])

    trunk = pos["shoulder"] - pos["hip"]
    lean = np.arctan2(trunk[:, 0], trunk[:, 1])
    thigh, shank = down("hip", "knee"), down("knee", "ankle")
    foot = pos["mtp"] - pos["heel"]
    pitch = np.arctan2(foot[:, 1], foot[:, 0])
    angles = {"pelvis_tilt_deg": lean, "hip_flexion_deg": thigh + lean,
              "knee_flexion_deg": thigh - shank, "ankle_dorsiflexion_deg": pitch - shank}
    table = {k: np.degrees(stride_average(t, v, hs, pct)) for k, v in angles.items()}
    T = float(np.mean(np.diff(t[hs])))
    stance = float(np.mean((t[to] - t[hs[:-1]]) / np.diff(t[hs])))
    mid = np.concatenate([np.arange(a + (b - a) // 3, a + 2 * (b - a) // 3)
                          for a, b in zip(hs[:-1], to)])
    belt = -float(np.median(vel["ankle"][mid, 0]))
    leg = float(np.mean(np.linalg.norm(pos["knee"] - pos["hip"], axis=1))
                + np.mean(np.linalg.norm(pos["ankle"] - pos["knee"], axis=1)))
    data = {
        "source": f"{trial.source}: mean of {hs.size - 1} strides",
        "cycle_time_s": T,
        "stride_length_mm": 1e3 * belt * T,
        "stance_percent": 100.0 * stance,
        "pelvis_tilt_offset_deg": 0.0,
        "samples": {"percent": pct.tolist(), **{k: v.tolist() for k, v in table.items()}},
    }
    if harmonics is not None:
        data["harmonics"] = int(harmonics)
    if both_legs:
        half = np.mod(pct - 50.0, 100.0)
        thigh_deg = np.degrees(stride_average(t, thigh, hs, half))
        cols: dict[str, Any] = {"percent": pct.tolist(),
                                "pelvis_tilt_deg": table["pelvis_tilt_deg"].tolist()}
        for k in ("hip_flexion_deg", "knee_flexion_deg", "ankle_dorsiflexion_deg"):
            cols[f"right_{k}"] = table[k].tolist()
            cols[f"left_{k}"] = np.degrees(stride_average(t, angles[k], hs, half)).tolist()
        cols["left_hip_flexion_deg"] = (thigh_deg + table["pelvis_tilt_deg"]).tolist()
        data["samples"] = cols
        del data["stance_percent"]
        data["events_percent"] = {"left_toe_off": 100.0 * stance - 50.0,
                                  "left_heel_strike": 50.0,
                                  "right_toe_off": 100.0 * stance}
    info = {"cycle_time_s": T, "stance_percent": 100.0 * stance, "stride_length_m": belt * T,
            "leg_length_m": leg, "height_m": leg / (0.530 - 0.039)}
    return data, info


def _joint_comparison(joint: str, pct: NDArray, model: NDArray, ref: NDArray,
                      stance_end: float, single: tuple[float, float]) -> JointComparison:
    stance = pct <= stance_end
    ss = (pct >= single[0]) & (pct <= single[1])
    return JointComparison(
        joint=joint, percent=pct, model_nm_per_kg=model, measured_nm_per_kg=ref,
        correlation=float(np.corrcoef(model, ref)[0, 1]),
        correlation_single_support=float(np.corrcoef(model[ss], ref[ss])[0, 1]),
        stance_peak_model=float(model[stance].max()),
        stance_peak_measured=float(ref[stance].max()))


def compare_trial(body: BodyModel, trial: LabTrial, published: Mapping[str, NDArray],
                  gait: GaitSpec, samples: int = 200
                  ) -> dict[str, dict[str, JointComparison]]:
    """The trial's mean stride: the model's and our bottom-up moments against the published.

    ``gait``: the trial's table imported (:func:`trial_gait_table`,
    :func:`.gait_import.gait_from_table`). Returns ``{"model": {...}, "bottom_up": {...}}``,
    each joint -> :class:`JointComparison` against the publisher's moments, over 0-100 % of the
    stride (51 points). Single support: from the mirrored opposite toe-off to the opposite
    heel strike (50 %).
    """
    pct = np.linspace(0.0, 100.0, 51)
    hs, _ = trial_events(trial)
    t = trial.time_s
    if published["time_s"].shape != t.shape or np.max(np.abs(published["time_s"] - t)) > 1e-6:
        raise ValueError("the published moments must be sampled at the trial's times")
    ours = bottom_up_moments(trial)
    T = gait.cycle_time_s
    tt = np.arange(samples) * T / samples
    a = analyze_gait(body, gait, t=tt)
    x = np.concatenate([100.0 * tt / T, [100.0]])
    stance_end = 100.0 * gait.stance_fraction
    single = (100.0 * float(gait.events["left_toe_off"]),
              100.0 * float(gait.events["left_heel_strike"]))
    out: dict[str, dict[str, JointComparison]] = {"model": {}, "bottom_up": {}}
    for joint in MEASURED_COLUMNS:
        ref = stride_average(t, published[joint], hs, pct)
        tau = -a.torque_nm[:, JOINTS.index(f"right_{joint}")] / body.total_mass_kg
        model = np.interp(pct, x, np.concatenate([tau, tau[:1]]))
        out["model"][joint] = _joint_comparison(joint, pct, model, ref, stance_end, single)
        out["bottom_up"][joint] = _joint_comparison(
            joint, pct, stride_average(t, ours[joint], hs, pct), ref, stance_end, single)
    return out
