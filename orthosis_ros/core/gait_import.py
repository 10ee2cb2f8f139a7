"""Gait import from the normalised tables gait labs publish, and a consistency check of any gait.

A normalised table gives sagittal joint angles in degrees at any number of samples over one gait
cycle, ``percent`` from 0 (right heel strike) to 100 (the 100 % row, if present, must repeat the
0 % one and is dropped). Columns:

=============================  =========================================================
``percent``                    0-100, strictly increasing
``pelvis_tilt_deg``            anterior tilt positive (lab convention); needed for rollover
``hip_flexion_deg``            hip flexion of the thigh relative to the pelvis
``knee_flexion_deg``           knee flexion
``ankle_dorsiflexion_deg``     ankle dorsiflexion, 0 with the foot flat under a vertical shank
``mtp_extension_deg``          optional: toe extension (else the toe is kept flat on the floor)
=============================  =========================================================

Unprefixed columns are the right leg, the left mirroring it half a cycle later; with ``right_``
and ``left_`` prefixes each leg has its own columns. Parameters (YAML keys, or ``# key: value``
lines at the top of a CSV; the caller's arguments override them): ``cycle_time_s`` (required),
``stride_length_mm`` (optional, checked against the footprints), and the events either as
``stance_percent`` (right toe-off; mirrored table) or ``events_percent`` (``left_toe_off``,
``left_heel_strike``, ``right_toe_off``). ``harmonics`` (default :data:`DEFAULT_HARMONICS`): the
table is fitted by a periodic Fourier series of that many harmonics of the stride frequency
(a low-pass that also makes it one periodic cycle) and resampled at :data:`KNOTS` knots, which
the gait interpolates by a periodic C2 cubic spline (``GaitSpec.interpolation = "cubic"``): an
Akima spline through the same knots is only C1, and its accelerations were off from the series'
own by up to 16 rad/s^2 at the knee of the measured trial in test/data, which the trunk-down
kinematics turn into HAT accelerations of metres per second squared.
``ankle_offset_deg`` is subtracted from the ankle angles (default: the stance foot's mean pitch
from the floor at mid-stance, from the opposite toe-off to halfway to the opposite heel strike,
so the foot is flat there; labs' static calibrations differ, and a foot pitched a few degrees
toe-up would roll on its heel through all of stance).
``pelvis_tilt_offset_deg`` is the tilt at which the trunk is upright (default: the table's
mean tilt): the HAT leans forward by ``tilt - offset``
and the model's hip angle is the lab's minus the offset, so the thigh keeps its lab orientation.

:func:`check_gait` evaluates any gait with a body and says what is inconsistent and where: a
trunk or hip jump at a stance switch, a foot landing above or below the floor, a front foot the
closed loop had to move, a swing foot in the floor, a knee range outside the mechanism's.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from .body import BodyModel
from .gait import EVENTS, LEG_JOINTS, GaitSpec

__all__ = [
    "TABLE_COLUMNS",
    "GaitIssue",
    "is_normalised_table",
    "gait_from_table",
    "load_table",
    "check_gait",
]

#: joint -> its column in a normalised table (without a side prefix)
TABLE_COLUMNS: dict[str, str] = {
    "hip": "hip_flexion_deg",
    "knee": "knee_flexion_deg",
    "ankle": "ankle_dorsiflexion_deg",
    "mtp": "mtp_extension_deg",
}
_TILT = "pelvis_tilt_deg"
_PARAMS = {"harmonics", "ankle_offset_deg", "cycle_time_s", "stride_length_mm",
           "stance_percent", "events_percent",
           "pelvis_tilt_offset_deg", "load_sharing", "contact_model", "source", "samples",
           "sample_dt_s"}
#: a table whose 0 % and 100 % rows differ by more than this is not one periodic cycle, deg
PERIODIC_TOL_DEG = 2.0


#: Fourier harmonics of the stride frequency kept from a table (6 at 1 Hz strides: the 6 Hz
#: low-pass usual for gait kinematics). The model differentiates the angles twice, and the trunk's
#: large inertia turns the noise of a 2 %-sampled pelvis tilt into tens of N m.
DEFAULT_HARMONICS = 6
#: knots per cycle of the smoothed table
KNOTS = 200


def _fourier(x: NDArray, y: NDArray, harmonics: int, at: NDArray) -> NDArray:
    """Least-squares periodic Fourier series (period 1) through (x, y), evaluated at ``at``."""
    def basis(u):
        cols = [np.ones_like(u)]
        for k in range(1, harmonics + 1):
            cols += [np.cos(2 * np.pi * k * u), np.sin(2 * np.pi * k * u)]
        return np.stack(cols, axis=1)

    coef, *_ = np.linalg.lstsq(basis(x), y, rcond=None)
    return basis(at) @ coef


@dataclass(frozen=True)
class GaitIssue:
    """One inconsistency: ``level`` "error" or "warning", a sentence with where and how much."""

    level: str
    message: str

    def __str__(self) -> str:
        return f"{self.level}: {self.message}"


def is_normalised_table(path: str | Path) -> bool:
    """True when the file is a normalised table (a ``percent`` column / ``samples`` key)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, UnicodeDecodeError):
        return False
    if path.suffix.lower() == ".csv":
        header = next((ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")),
                      "")
        return "percent" in [c.strip() for c in header.split(",")]
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return False
    return isinstance(data, Mapping) and "samples" in data


def _read_csv(path: Path) -> dict[str, Any]:
    text = path.read_text(encoding="utf-8")
    meta_lines, body_lines = [], []
    for ln in text.splitlines():
        if ln.startswith("#"):
            content = ln[1:].strip()
            if ":" in content and not body_lines and content.split(":", 1)[0].strip() in _PARAMS:
                meta_lines.append(content)
        elif ln.strip():
            body_lines.append(ln)
    try:
        meta = yaml.safe_load("\n".join(meta_lines)) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: the '# key: value' header is not valid YAML: {exc}") from None
    rows = list(csv.DictReader(io.StringIO("\n".join(body_lines))))
    if not rows:
        raise ValueError(f"{path}: no data rows")
    samples: dict[str, list[float]] = {}
    for c in rows[0]:
        vals = []
        for i, r in enumerate(rows):
            try:
                vals.append(float(r[c]))
            except (TypeError, ValueError):
                raise ValueError(f"{path}: data row {i + 1}, column {c!r}: not a number: "
                                 f"{r[c]!r}") from None
        samples[c.strip()] = vals
    return {**meta, "samples": samples}


def _col(samples: Mapping[str, Any], name: str, n: int, where: str) -> NDArray | None:
    if name not in samples:
        return None
    a = np.asarray(samples[name], dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: column {name!r} needs {n} finite numbers")
    return a


def gait_from_table(data: Mapping[str, Any], *, where: str = "gait table",
                    cycle_time_s: float | None = None, stride_length_m: float | None = None,
                    stance_percent: float | None = None
                    ) -> tuple[GaitSpec, list[GaitIssue]]:
    """A rollover :class:`GaitSpec` from a normalised table, and what the import noticed.

    Raises ``ValueError`` naming ``where`` and the key or column that is wrong.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: must be a mapping")
    unknown = set(data) - _PARAMS
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed {sorted(_PARAMS)}")
    samples = data.get("samples")
    if not isinstance(samples, Mapping) or "percent" not in samples:
        raise ValueError(f"{where}: needs samples with a 'percent' column")
    pct = np.asarray(samples["percent"], dtype=float)
    n = pct.size
    if n < 6 or not np.all(np.isfinite(pct)) or np.any(np.diff(pct) <= 0):
        raise ValueError(f"{where}: 'percent' needs at least 6 strictly increasing numbers")
    if pct[0] < 0 or pct[-1] > 100:
        raise ValueError(f"{where}: 'percent' must lie in 0..100, got {pct[0]:g}..{pct[-1]:g}")
    sides = {"right", "left"} if any(str(c).startswith("left_") for c in samples) else {"right"}
    allowed = {"percent", _TILT}
    for side in sides:
        for c in TABLE_COLUMNS.values():
            allowed |= {f"{side}_{c}"} | ({c} if sides == {"right"} else set())
    bad = set(samples) - allowed
    if bad:
        raise ValueError(f"{where}: unknown column(s) {sorted(bad)}; allowed {sorted(allowed)}")
    issues: list[GaitIssue] = []

    def leg(side: str) -> dict[str, NDArray]:
        out = {}
        for j in LEG_JOINTS:
            name = TABLE_COLUMNS[j]
            a = _col(samples, f"{side}_{name}", n, where)
            if a is None and sides == {"right"}:
                a = _col(samples, name, n, where)
            if a is None:
                if j == "mtp":
                    continue
                raise ValueError(f"{where}: missing column {f'{side}_{name}'!r} (or {name!r})")
            out[j] = a
        return out

    legs = {s: leg(s) for s in sorted(sides)}
    tilt = _col(samples, _TILT, n, where)
    contact_model = str(data.get("contact_model", "rollover"))
    if contact_model != "rollover":
        raise ValueError(f"{where}: a normalised table (0 % = right heel strike) is imported "
                         f"with the rollover contact model, got contact_model {contact_model!r}")
    if tilt is None:
        raise ValueError(f"{where}: the rollover contact model needs a {_TILT!r} column (the "
                         "trunk's orientation)")
    mtp_given = all("mtp" in v for v in legs.values())
    if not mtp_given and any("mtp" in v for v in legs.values()):
        raise ValueError(f"{where}: give mtp_extension_deg for both legs or for neither")

    # one periodic cycle: drop a 100 % row that repeats 0 %
    keep = np.ones(n, dtype=bool)
    if pct[-1] >= 100.0 - 1e-9:
        if pct[0] > 1e-9:
            raise ValueError(f"{where}: a 100 % row needs a 0 % row to repeat")
        keep[-1] = False
        cols = [(f"{s}_{j}", v[j]) for s, v in legs.items() for j in v]
        if tilt is not None:
            cols.append(("pelvis_tilt", tilt))
        for name, a in cols:
            if abs(a[-1] - a[0]) > PERIODIC_TOL_DEG:
                issues.append(GaitIssue("warning", (
                    f"{where}: {name} is {a[0]:.2f} deg at 0 % and {a[-1]:.2f} deg at 100 %: "
                    f"the table is not one periodic cycle (the 100 % row is dropped)")))

    def number(key: str, override: float | None, default: float | None = None) -> float | None:
        if override is not None:
            return float(override)
        v = data.get(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}: {key} must be a number, got {v!r}")
        return float(v)

    T = number("cycle_time_s", cycle_time_s)
    if T is None or T <= 0:
        raise ValueError(f"{where}: cycle_time_s (s, > 0) is required for a normalised table")
    stride = number("stride_length_mm", None if stride_length_m is None else stride_length_m * 1e3)
    if stride is None or stride <= 0:
        raise ValueError(f"{where}: stride_length_mm (> 0) is required; it is checked against "
                         "the footprints the kinematics put down")
    mirrored = sides == {"right"}
    ev_given = data.get("events_percent")
    stance = number("stance_percent", stance_percent)
    if ev_given is not None and data.get("stance_percent") is not None:
        raise ValueError(f"{where}: give stance_percent or events_percent, not both (they can "
                         f"disagree: stance_percent {data['stance_percent']!r}, "
                         f"events_percent {ev_given!r})")
    if ev_given is not None and stance is not None:  # a parameter over the table's events
        issues.append(GaitIssue("warning", (
            f"{where}: stance_percent {stance:g} (given as a parameter) replaces the table's "
            f"events_percent {dict(ev_given) if isinstance(ev_given, Mapping) else ev_given!r}")))
    if ev_given is not None and stance is None:
        if not isinstance(ev_given, Mapping) or set(ev_given) != set(EVENTS):
            raise ValueError(f"{where}: events_percent needs exactly {list(EVENTS)}")
        ev = {}
        for k in EVENTS:
            v = ev_given[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 100:
                raise ValueError(f"{where}: events_percent.{k} must be a number in (0, 100), "
                                 f"got {v!r}")
            ev[k] = float(v) / 100
    elif stance is not None:
        ev = {"right_toe_off": stance / 100}
        ev_given = None
    else:
        raise ValueError(f"{where}: give stance_percent (right toe-off, % of the cycle) or "
                         f"events_percent")
    if mirrored:
        to_r = ev["right_toe_off"]
        mirror_ev = {"left_toe_off": to_r - 0.5, "left_heel_strike": 0.5, "right_toe_off": to_r}
        if ev_given is not None:
            for k in EVENTS:
                if abs(mirror_ev[k] - ev[k]) > 0.01:
                    issues.append(GaitIssue("warning", (
                        f"{where}: {k} is {100 * ev[k]:.2f} % but the mirrored left leg puts it "
                        f"at {100 * mirror_ev[k]:.2f} %; using {100 * mirror_ev[k]:.2f} %")))
        ev = mirror_ev
    if not 0.5 < ev["right_toe_off"] < 1.0:
        raise ValueError(f"{where}: right toe-off must lie between 50 and 100 % (double "
                         f"support), got {100 * ev['right_toe_off']:.2f} %")

    offset = number("pelvis_tilt_offset_deg", None, float(np.mean(tilt[keep])))
    h = number("harmonics", None, DEFAULT_HARMONICS)
    if h is None or h < 1 or h != int(h):
        raise ValueError(f"{where}: harmonics must be a positive integer, got {h!r}")
    x = pct[keep] / 100.0
    if int(h) > (x.size - 1) // 2:
        raise ValueError(f"{where}: harmonics={int(h)} needs at least {2 * int(h) + 1} samples "
                         f"per cycle, the table has {x.size}")
    fine = np.arange(KNOTS) / KNOTS
    t_knots = fine * T
    smooth = lambda a: _fourier(x, a[keep], int(h), fine)  # noqa: E731
    deg = {s: {j: smooth(v[j]) for j in v} for s, v in legs.items()}
    tilt_s = smooth(tilt)
    # the stance foot flat at mid-stance: remove its mean pitch there from the ankle angle
    mid = (fine >= ev["left_toe_off"]) & (fine <= 0.5 * (ev["left_toe_off"]
                                                          + ev["left_heel_strike"]))
    for side, v in deg.items():
        pitch = -tilt_s + v["hip"] - v["knee"] + v["ankle"]  # toe up positive, deg
        shift = 0.0 if side == "right" else 0.5
        window = np.roll(mid, int(round(shift * KNOTS)))
        a_off = number("ankle_offset_deg", None, float(np.mean(pitch[window])))
        v["ankle"] = v["ankle"] - a_off
        if abs(a_off) > 1.0 and data.get("ankle_offset_deg") is None:
            issues.append(GaitIssue("warning", (
                f"{where}: the {side} foot is pitched {a_off:+.1f} deg (toe up positive) at "
                f"mid-stance by the table's angles; its ankle angle is shifted by "
                f"{-a_off:+.1f} deg so that the foot is flat there (set ankle_offset_deg to "
                f"choose)")))
    rad = {s: {j: np.deg2rad(v[j]) for j in v} for s, v in deg.items()}
    for s in rad:
        if offset is not None:
            rad[s]["hip"] = rad[s]["hip"] - np.deg2rad(offset)
        if "mtp" not in rad[s]:
            rad[s]["mtp"] = np.zeros(KNOTS)
    lean = np.deg2rad(tilt_s - offset)
    source = str(data.get("source", where))
    dt = number("sample_dt_s", None, T / 100)
    spec = GaitSpec(
        cycle_time_s=T,
        sample_dt_s=float(dt),
        stride_length_m=stride * 1e-3,
        # (the paper's phase fractions are not used by the rollover model; these say where
        # double support starts in a half cycle, for reports)
        flat_foot_fraction=2.0 - 2.0 * ev["right_toe_off"],
        double_support_fraction=2.0 - 2.0 * ev["right_toe_off"],
        knot_time_s=t_knots,
        right=rad["right"],
        left=rad.get("left"),
        source=source,
        load_sharing=str(data.get("load_sharing", "smooth")),
        contact_model=contact_model,
        trunk_lean=lean,
        events=ev,
        mtp_given=mtp_given,
        interpolation="cubic",
    )
    return spec, issues


def load_table(path: str | Path, **overrides) -> tuple[GaitSpec, list[GaitIssue]]:
    """Load a normalised table from CSV or YAML (see the module); ``overrides`` as in
    :func:`gait_from_table`."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"gait table not found: {path}")
    if path.suffix.lower() == ".csv":
        data = _read_csv(path)
    else:
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML: {exc}") from None
    data = dict(data)
    data.setdefault("source", f"table {path.name}")
    return gait_from_table(data, where=str(path), **overrides)


def check_gait(body: BodyModel, spec: GaitSpec, mechanism=None, *, samples: int = 2000,
               slip_tol_m: float = 0.01, angle_tol_deg: float = 3.0,
               stride_tol: float = 0.1) -> list[GaitIssue]:
    """Evaluate ``spec`` densely (``samples`` per cycle) and list what is inconsistent.

    Errors: the gait cannot be evaluated (e.g. the hip out of the front leg's reach). Warnings:
    a trunk or hip jump at a stance switch, a landing foot off the floor, a front foot that
    slides or sinks in double support, a swing foot in the floor, a stride that differs from
    the declared one, a knee outside the mechanism's valid range (with the time and angle).
    """
    from . import fourbar as fb
    from .analysis import gait_samples
    from .kinematics import SEG_INDEX, forward_kinematics
    from .rollover import evaluate_rollover

    issues: list[GaitIssue] = [GaitIssue(*n.split(": ", 1)) for n in spec.notes]
    T = spec.cycle_time_s
    t = np.arange(samples) * (T / samples)
    name = spec.source or "gait"
    try:
        if spec.contact_model == "rollover":
            g, info = evaluate_rollover(body, spec, t)
            stride = info.stride_length_m
            for side, h in info.landing_height_m.items():
                if abs(h) > slip_tol_m:
                    where = "above" if h > 0 else "below"
                    issues.append(GaitIssue("warning", (
                        f"{name}: the {side} foot lands with its {info.landing_point[side]} "
                        f"{abs(h) * 1e3:.1f} mm {where} the floor (the table's leg lengths do "
                        f"not fit this body, or its angles disagree)")))
            for what, (d, when) in (("slides", info.front_slide_m),
                                    ("sinks into the floor" if info.front_sink_m[0] < 0 else
                                     "lifts off the floor", info.front_sink_m)):
                if abs(d) > slip_tol_m:
                    issues.append(GaitIssue("warning", (
                        f"{name}: in double support the front foot {what} by {abs(d) * 1e3:.1f}"
                        f" mm (at t={when:.3f} s): the table's two legs disagree on where the "
                        f"front foot is, and the hip jumps at the next stance switch")))
            if abs(stride - spec.stride_length_m) > stride_tol * spec.stride_length_m:
                issues.append(GaitIssue("warning", (
                    f"{name}: the footprints are {stride * 1e3:.0f} mm apart per stride, the "
                    f"table says {spec.stride_length_m * 1e3:.0f} mm (a different body size?)")))
        else:
            g = gait_samples(body, spec, t)
    except ValueError as exc:
        issues.append(GaitIssue("error", f"{name}: {exc}"))
        return issues
    kin = forward_kinematics(body, g.q, g.qd, g.qdd, g.stance_right, g.root, base=g.base)
    # trunk and hip continuity at each stance switch (between the last sample before and the
    # first after, compared with what their motion between samples explains)
    switch = np.flatnonzero(g.stance_right[1:] != g.stance_right[:-1]) + 1
    hat = SEG_INDEX["hat"]
    dt = T / samples
    for i in switch:
        dth = kin.theta[i, hat] - kin.theta[i - 1, hat]
        expect = 0.5 * (kin.omega[i, hat] + kin.omega[i - 1, hat]) * dt
        if abs(math.degrees(dth - expect)) > 0.5:
            issues.append(GaitIssue("warning", (
                f"{name}: the trunk turns by {math.degrees(dth - expect):+.1f} deg at the stance "
                f"switch at t={g.t[i]:.3f} s (the new stance leg's angles put the body "
                f"elsewhere)")))
        hip = kin.points["hip"]
        hv = kin.velocities["hip"]
        dx = hip[i] - hip[i - 1] - 0.5 * (hv[i] + hv[i - 1]) * dt
        if np.hypot(*dx) > slip_tol_m:
            issues.append(GaitIssue("warning", (
                f"{name}: the hip jumps by {np.hypot(*dx) * 1e3:.1f} mm at the stance switch at "
                f"t={g.t[i]:.3f} s")))
    # a swing foot in the floor
    for side in ("right", "left"):
        swing = (g.stance_right != (side == "right")) & ~g.double_support
        if not swing.any():
            continue
        y = np.min([kin.points[f"{side}_{p}"][:, 1] for p in ("heel", "mtp", "tip")], axis=0)
        y = np.where(swing, y, np.inf)
        k = int(np.argmin(y))
        if y[k] < -slip_tol_m:
            issues.append(GaitIssue("warning", (
                f"{name}: the {side} swing foot is {-y[k] * 1e3:.1f} mm in the floor at "
                f"t={g.t[k]:.3f} s")))
    if mechanism is not None:
        lo, hi = fb.rocker_range(mechanism)
        for side in ("right", "left"):
            from .kinematics import JOINTS

            knee = g.q[:, JOINTS.index(f"{side}_knee")]
            alpha = mechanism.mounting_angle_rad + mechanism.direction * knee
            ok = np.asarray(fb.valid_samples(mechanism, alpha), dtype=bool)
            if not ok.all():
                k = int(np.argmax(~ok))
                issues.append(GaitIssue("warning", (
                    f"{name}: the {side} knee at {math.degrees(knee[k]):.1f} deg (t={g.t[k]:.3f}"
                    f" s) is outside the mechanism's valid range (rocker "
                    f"{math.degrees(float(np.min(lo))):.1f}..{math.degrees(float(np.max(hi))):.1f}"
                    f" deg); the knee spans {math.degrees(knee.min()):.1f}.."
                    f"{math.degrees(knee.max()):.1f} deg")))
    return issues
