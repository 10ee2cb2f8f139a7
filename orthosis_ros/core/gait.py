"""Gait: joint-angle knot tables interpolated by periodic splines, and the contact phases.

A gait is data (``config/gait_*.yaml`` or a CSV of sampled angles). The right leg's joint angles
are given over one cycle ``[0, T)``: stance in the first half, swing in the second. By default
the left leg is the same motion half a cycle later (paper §V-A: right stance 0-4 s, left stance
4-8 s). Each joint angle is a periodic Akima spline (paper assumption 11), so angle, rate and
acceleration exist at any time. Akima is only C1: its acceleration jumps at every knot and, on a
smooth curve, is off by up to ~1/2 of the curvature where that changes sign (its slopes weight
the neighbouring secants unequally there). A gait can instead ask for a periodic C2 cubic spline
(``interpolation: cubic``); imported lab tables do (:mod:`.gait_import`), since their knots
sample a smooth Fourier series whose accelerations the model must reproduce.

Contact phases of each half cycle (fractions of the half, paper §V-B for the defaults):

* ``flat_foot`` from 0 to ``flat_foot_fraction``: the whole stance foot is down, single support;
* ``toe_only`` up to ``double_support_fraction``: the stance heel is off, single support;
* ``double`` for the rest of the half: the front foot has landed, the rear foot is on its toe.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import Akima1DInterpolator, CubicSpline, PPoly

from .config import load_config
from .dynamics import load_share
from .kinematics import JOINTS

__all__ = [
    "LEG_JOINTS",
    "CONTACT_PHASES",
    "CONTACT_MODELS",
    "EVENTS",
    "INTERPOLATIONS",
    "BaseMotion",
    "GaitSpec",
    "GaitSamples",
    "gait_from_mapping",
    "load_gait",
    "load_gait_csv",
    "evaluate_gait",
    "sample_times",
]

LEG_JOINTS: tuple[str, ...] = ("hip", "knee", "ankle", "mtp")
#: Support phases. The paper's three first (their indices are published by the gait-phase node);
#: ``heel_only`` and ``tip_only`` occur only with the rollover contact model.
CONTACT_PHASES: tuple[str, ...] = ("flat_foot", "toe_only", "double", "heel_only", "tip_only")
#: Foot-floor contact models: the paper's (stance toe flat, flat-foot then toe-only phases at
#: fixed fractions of a half cycle) and ``rollover`` (heel strike, foot flat, heel rise, toe-off;
#: see :mod:`.rollover`).
CONTACT_MODELS: tuple[str, ...] = ("paper", "rollover")
#: Events of the rollover model, fractions of the cycle from the right heel strike (0).
EVENTS: tuple[str, ...] = ("left_toe_off", "left_heel_strike", "right_toe_off")
#: Knot interpolations: the paper's periodic Akima spline (C1) or a periodic C2 cubic spline.
INTERPOLATIONS: tuple[str, ...] = ("akima", "cubic")
_PAD = 4  # knots wrapped on each side so the periodic Akima spline has full stencils


@dataclass(frozen=True)
class GaitSpec:
    """Validated gait table. Angles in radians, times in seconds.

    ``knot_time_s`` (K,) increasing over ``[0, cycle_time_s)``; ``right`` maps each of
    :data:`LEG_JOINTS` to (K,) angles. ``left`` is ``None`` to mirror the right leg half a cycle
    later, or its own table on the same knots.

    ``load_sharing`` is one of :data:`.dynamics.LOAD_SHARING` (double support: smooth transfer
    or the paper's equal split; ``equal`` unless the gait says otherwise, so gaits and recorded
    runs from before the choice existed keep their numbers; imported lab tables default to
    ``smooth``). ``contact_model`` is one of :data:`CONTACT_MODELS`; the
    ``rollover`` model needs ``trunk_lean`` (K,), the HAT's forward lean from the vertical (rad),
    which fixes the body's orientation, and ``events`` (fractions of the cycle, right heel strike
    at 0, in the order 0 < left_toe_off < left_heel_strike < right_toe_off < 1). ``mtp_given``
    False means the table had no MTP angles: the rollover model then keeps the toe flat on the
    floor while the heel is up (see :mod:`.rollover`). ``interpolation`` is one of
    :data:`INTERPOLATIONS`: ``akima`` (paper assumption 11, the default) or ``cubic``, a periodic
    C2 cubic spline through the same knots (continuous accelerations).
    """

    cycle_time_s: float
    sample_dt_s: float
    stride_length_m: float
    flat_foot_fraction: float
    double_support_fraction: float
    knot_time_s: NDArray[np.float64]
    right: Mapping[str, NDArray[np.float64]]
    left: Mapping[str, NDArray[np.float64]] | None = None
    source: str = ""
    load_sharing: str = "equal"
    contact_model: str = "paper"
    trunk_lean: NDArray[np.float64] | None = None
    events: Mapping[str, float] | None = None
    mtp_given: bool = True
    notes: tuple[str, ...] = ()
    interpolation: str = "akima"
    splines: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("cycle_time_s", "sample_dt_s", "stride_length_m"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"gait.{name} must be positive and finite, got {v!r}")
        if self.sample_dt_s > self.cycle_time_s:
            raise ValueError("gait.sample_dt_s must not exceed gait.cycle_time_s")
        if not (0.0 < self.flat_foot_fraction <= self.double_support_fraction <= 1.0):
            raise ValueError(
                "gait phases need 0 < flat_foot_fraction <= double_support_fraction <= 1, got "
                f"{self.flat_foot_fraction} and {self.double_support_fraction}"
            )
        t = np.asarray(self.knot_time_s, dtype=float)
        if t.ndim != 1 or t.size < 5:
            raise ValueError("gait knots: time_s needs at least 5 knots")
        if not np.all(np.isfinite(t)):
            raise ValueError("gait knots: time_s has non-finite values")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"gait knots: time_s must increase strictly (at knot {i + 1})")
        if t[0] < 0 or t[-1] >= self.cycle_time_s:
            raise ValueError(
                f"gait knots: time_s must lie in [0, cycle_time_s={self.cycle_time_s}), "
                f"got {t[0]}..{t[-1]}"
            )
        for leg_name, leg in (("right", self.right), ("left", self.left)):
            if leg is None:
                continue
            missing = set(LEG_JOINTS) - set(leg)
            if missing:
                raise ValueError(f"gait knots: missing {leg_name} joint(s) {sorted(missing)}")
            for j in LEG_JOINTS:
                a = np.asarray(leg[j], dtype=float)
                if a.shape != t.shape:
                    raise ValueError(
                        f"gait knots: {leg_name}_{j} has {a.size} values for {t.size} knots"
                    )
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"gait knots: {leg_name}_{j} has non-finite values")
        if self.load_sharing not in ("smooth", "equal"):
            raise ValueError(f"gait.load_sharing must be 'smooth' or 'equal', got "
                             f"{self.load_sharing!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"gait.interpolation must be one of {list(INTERPOLATIONS)}, got "
                             f"{self.interpolation!r}")
        if self.contact_model not in CONTACT_MODELS:
            raise ValueError(f"gait.contact_model must be one of {list(CONTACT_MODELS)}, got "
                             f"{self.contact_model!r}")
        if self.trunk_lean is not None:
            a = np.asarray(self.trunk_lean, dtype=float)
            if a.shape != t.shape or not np.all(np.isfinite(a)):
                raise ValueError(f"gait knots: trunk_lean needs {t.size} finite values")
        if self.contact_model == "rollover":
            if self.trunk_lean is None:
                raise ValueError("gait: contact_model 'rollover' needs the trunk's lean "
                                 "(knots.trunk_lean_deg, or pelvis tilt in an imported table)")
            ev = dict(self.events or {})
            missing = set(EVENTS) - set(ev)
            if missing:
                raise ValueError(f"gait.events: missing {sorted(missing)} (fractions of the "
                                 "cycle from the right heel strike)")
            order = [0.0] + [float(ev[k]) for k in EVENTS] + [1.0]
            if not all(a < b for a, b in zip(order, order[1:])):
                raise ValueError(
                    "gait.events must satisfy 0 < left_toe_off < left_heel_strike < "
                    f"right_toe_off < 1, got {', '.join(f'{k}={ev[k]:g}' for k in EVENTS)}")
        for joint in JOINTS:
            side, kind = joint.split("_", 1)
            self.splines[joint] = self._spline(side, kind)
        if self.trunk_lean is not None:
            self.splines["trunk_lean"] = self._periodic(np.asarray(self.trunk_lean, float), 0.0)

    def _spline(self, side: str, kind: str) -> PPoly:
        T = self.cycle_time_s
        shift = 0.0
        if side == "left" and self.left is not None:
            y = np.asarray(self.left[kind], dtype=float)
        else:
            y = np.asarray(self.right[kind], dtype=float)
            if side == "left":
                shift = T / 2
        return self._periodic(y, shift)

    def _periodic(self, y: NDArray, shift: float) -> PPoly:
        T = self.cycle_time_s
        t = np.asarray(self.knot_time_s, dtype=float)
        if self.interpolation == "cubic":
            # one exactly periodic C2 cubic over [t0, t0 + T], its pieces repeated so that the
            # breakpoints are laid out as the Akima spline's (x[_PAD] is t0)
            one = CubicSpline(np.concatenate([t, t[:1] + T]), np.concatenate([y, y[:1]]),
                              bc_type="periodic")
            k = t.size
            x = np.concatenate([t[k - _PAD:] - T, t, t[: _PAD + 1] + T])
            c = np.concatenate([one.c[:, k - _PAD:], one.c, one.c[:, :_PAD]], axis=1)
            return PPoly(c, x + shift, extrapolate=False)
        tt = np.concatenate([t[-_PAD:] - T, t, t[:_PAD] + T])
        yy = np.concatenate([y[-_PAD:], y, y[:_PAD]])
        return Akima1DInterpolator(tt + shift, yy)

    @property
    def stance_fraction(self) -> float:
        """Right stance (heel strike to toe-off) as a fraction of the cycle."""
        if self.contact_model == "rollover":
            return float(self.events["right_toe_off"])
        return 0.5 + 0.5 * (1.0 - self.double_support_fraction)

    @property
    def half_cycle_s(self) -> float:
        return self.cycle_time_s / 2

    @property
    def step_length_m(self) -> float:
        return self.stride_length_m / 2

    def with_cycle_time(self, cycle_time_s: float) -> GaitSpec:
        """The same gait played over another cycle time (knot times scaled)."""
        k = float(cycle_time_s) / self.cycle_time_s
        return dataclasses.replace(
            self,
            cycle_time_s=float(cycle_time_s),
            sample_dt_s=self.sample_dt_s * k,
            knot_time_s=np.asarray(self.knot_time_s) * k,
            splines={},
        )


@dataclass(frozen=True)
class BaseMotion:
    """Motion of the stance (root) toe: its absolute angle and its tip's velocity, per sample.

    ``angle``, ``rate``, ``acc`` (N,) in rad, rad/s, rad/s^2 (0 while the toe lies flat);
    ``vel``, ``acc_xy`` (N, 2) of the root toe tip in m/s and m/s^2 (0 while it is the fixed
    point of contact). The tip's position is ``GaitSamples.root``.
    """

    angle: NDArray[np.float64]
    rate: NDArray[np.float64]
    acc: NDArray[np.float64]
    vel: NDArray[np.float64]
    acc_xy: NDArray[np.float64]


@dataclass(frozen=True)
class GaitSamples:
    """The gait evaluated at times ``t`` (N,). Joint arrays are (N, 8) in :data:`JOINTS` order.

    ``rear_share`` (N,): the rear foot's share of the ground wrench (1 in single support), or
    ``None`` for the paper's equal split. ``base``: the root toe's motion (``None``: flat and
    still, the paper's contact). ``support_x_m``: (N, 2) rear and front edges of the support
    polygon when the contact model computes them from the feet (rollover), else ``None``.
    ``double_fraction`` (N,): progress through double support in [0, 1) (0 in single support).
    ``foot_patches_x_m``: (N, 2, 2) [lo, hi] of the rear and front foot's contact with the floor
    (rollover), else ``None`` (the paper's patches, see :func:`.dynamics.default_patches`).
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    stance_right: NDArray[np.bool_]
    contact: NDArray[np.str_]  # one of CONTACT_PHASES per sample
    root: NDArray[np.float64]  # (N, 2) stance toe tip in the world, m
    front_root: NDArray[np.float64]  # (N, 2) where the front toe tip lands, m
    step_index: NDArray[np.int64]
    cycle_fraction: NDArray[np.float64]  # (N,) in [0, 1)
    rear_share: NDArray[np.float64] | None = None
    base: BaseMotion | None = None
    support_x_m: NDArray[np.float64] | None = None
    double_fraction: NDArray[np.float64] | None = None
    foot_patches_x_m: NDArray[np.float64] | None = None

    @property
    def double_support(self) -> NDArray[np.bool_]:
        return self.contact == "double"


def sample_times(spec: GaitSpec, cycles: int = 1) -> NDArray[np.float64]:
    """The default sampling: ``0, dt, ..., cycles * T`` inclusive (201 samples for 8 s / 0.04 s)."""
    n = int(round(cycles * spec.cycle_time_s / spec.sample_dt_s))
    return np.arange(n + 1) * spec.sample_dt_s


def _spline_values(spec: GaitSpec, name: str, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Value, rate and acceleration of one periodic spline of ``spec`` at times ``t``."""
    T = spec.cycle_time_s
    s = spec.splines[name]
    x = np.mod(np.mod(t, T) - s.x[_PAD], T) + s.x[_PAD]
    # A time on a knot (up to rounding) takes the piece that starts there, whatever cycle it
    # is in: Akima is only C1, so the acceleration differs between the two sides of a knot.
    k = np.clip(np.searchsorted(s.x, x), 1, s.x.size - 1)
    near = np.where(np.abs(s.x[k] - x) < np.abs(s.x[k - 1] - x), s.x[k], s.x[k - 1])
    x = np.where(np.abs(near - x) < 1e-9 * T, near, x)
    return s(x), s(x, 1), s(x, 2)


def joint_values(spec: GaitSpec, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Joint angles, rates and accelerations (N, 8) of the knot tables at times ``t``."""
    q = np.empty((t.size, len(JOINTS)))
    qd = np.empty_like(q)
    qdd = np.empty_like(q)
    for i, joint in enumerate(JOINTS):
        q[:, i], qd[:, i], qdd[:, i] = _spline_values(spec, joint, t)
    return q, qd, qdd


def trunk_values(spec: GaitSpec, t: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The trunk's forward lean (rad), its rate and acceleration at times ``t``."""
    if spec.trunk_lean is None:
        raise ValueError("gait has no trunk lean")
    return _spline_values(spec, "trunk_lean", t)


def evaluate_gait(spec: GaitSpec, t: NDArray | float) -> GaitSamples:
    """Joint angles, rates, accelerations and contact phase at times ``t`` (s, any rate).

    The paper's contact model only; a ``rollover`` gait needs the body to place its feet, see
    :func:`.rollover.evaluate_rollover` (or :func:`.analysis.gait_samples`, which dispatches).
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError("t must be a finite 1-D array of times in seconds")
    if spec.contact_model != "paper":
        raise ValueError(f"evaluate_gait handles the paper's contact model; this gait uses "
                         f"{spec.contact_model!r} (use core.analysis.gait_samples)")
    T = spec.cycle_time_s
    half = spec.half_cycle_s
    # Round to a nanosecond before classifying, so 3.0 s is not 2.9999999999 s.
    tr = np.round(t, 9)
    q, qd, qdd = joint_values(spec, t)
    step = np.floor(tr / half).astype(np.int64)
    local = np.round((tr - step * half) / half, 9)
    contact = np.where(
        local < spec.flat_foot_fraction,
        "flat_foot",
        np.where(local < spec.double_support_fraction, "toe_only", "double"),
    )
    stance_right = np.mod(step, 2) == 0
    root = np.stack([step * spec.step_length_m, np.zeros_like(tr)], axis=1)
    front = np.stack([(step + 1) * spec.step_length_m, np.zeros_like(tr)], axis=1)
    dsf = spec.double_support_fraction
    ds_frac = np.where(local >= dsf, (local - dsf) / max(1.0 - dsf, 1e-300), 0.0)
    share = None
    if spec.load_sharing == "smooth":
        share = np.where(contact == "double", load_share(ds_frac), 1.0)
    return GaitSamples(t, q, qd, qdd, stance_right, contact.astype(str), root, front, step,
                       np.mod(tr, T) / T, rear_share=share, double_fraction=ds_frac)


_TOP = {
    "source",
    "cycle_time_s",
    "sample_dt_s",
    "stride_length_mm",
    "flat_foot_fraction",
    "double_support_fraction",
    "mirror_left",
    "knots",
    "designed_by",
    "load_sharing",
    "contact_model",
    "events",
}


def _num(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    return float(v)


def gait_from_mapping(data: Mapping[str, Any], cycle_time_s: float | None = None) -> GaitSpec:
    """Build a :class:`GaitSpec` from the layout of ``config/gait_reduced.yaml``.

    ``knots`` has ``time_s`` and ``<side>_<joint>_deg`` lists. ``cycle_time_s`` overrides the
    table's cycle time (knots are scaled with it).
    """
    if not isinstance(data, Mapping):
        raise ValueError("gait config must be a mapping")
    unknown = set(data) - _TOP
    if unknown:
        raise ValueError(f"gait: unknown key(s) {sorted(unknown)}; allowed {sorted(_TOP)}")
    for key in ("cycle_time_s", "stride_length_mm", "knots"):
        if key not in data:
            raise ValueError(f"gait: missing key {key!r}")
    knots = data["knots"]
    if not isinstance(knots, Mapping) or "time_s" not in knots:
        raise ValueError("gait.knots must be a mapping with a time_s list")
    mirror = bool(data.get("mirror_left", True))
    contact_model = str(data.get("contact_model", "paper"))
    allowed = {"time_s", "trunk_lean_deg"} | {f"right_{j}_deg" for j in LEG_JOINTS}
    if not mirror:
        allowed |= {f"left_{j}_deg" for j in LEG_JOINTS}
    unknown = set(knots) - allowed
    if unknown:
        raise ValueError(f"gait.knots: unknown column(s) {sorted(unknown)}; allowed {sorted(allowed)}")
    # the rollover model can do without MTP angles (the toe is then kept flat while on the floor)
    mtp_given = contact_model != "rollover" or any(k.endswith("_mtp_deg") for k in knots)
    n_knots = len(knots["time_s"]) if isinstance(knots["time_s"], (list, tuple)) else 0

    def leg(side: str) -> dict[str, NDArray]:
        out = {}
        for j in LEG_JOINTS:
            key = f"{side}_{j}_deg"
            if key not in knots:
                if j == "mtp" and not mtp_given:
                    out[j] = np.zeros(n_knots)
                    continue
                raise ValueError(f"gait.knots: missing column {key!r}")
            out[j] = np.deg2rad(np.asarray(knots[key], dtype=float))
        return out

    events = data.get("events")
    if events is not None:
        if not isinstance(events, Mapping) or set(events) - set(EVENTS):
            raise ValueError(f"gait.events must be a mapping with keys {list(EVENTS)}, got "
                             f"{events!r}")
        events = {k: _num(f"gait.events.{k}", v) for k, v in events.items()}
    trunk = knots.get("trunk_lean_deg")

    spec = GaitSpec(
        cycle_time_s=_num("gait.cycle_time_s", data["cycle_time_s"]),
        sample_dt_s=_num("gait.sample_dt_s", data.get("sample_dt_s", 0.04)),
        stride_length_m=_num("gait.stride_length_mm", data["stride_length_mm"]) * 1e-3,
        flat_foot_fraction=_num("gait.flat_foot_fraction", data.get("flat_foot_fraction", 0.75)),
        double_support_fraction=_num(
            "gait.double_support_fraction", data.get("double_support_fraction", 1.0)
        ),
        knot_time_s=np.asarray(knots["time_s"], dtype=float),
        right=leg("right"),
        left=None if mirror else leg("left"),
        source=str(data.get("source", "")),
        # absent: the paper's split, as every gait and recorded run before the key existed
        load_sharing=str(data.get("load_sharing", "equal")),
        contact_model=contact_model,
        trunk_lean=None if trunk is None else np.deg2rad(np.asarray(trunk, dtype=float)),
        events=events,
        mtp_given=mtp_given,
    )
    if cycle_time_s is not None:
        spec = spec.with_cycle_time(cycle_time_s)
    return spec


def load_gait(path: str | Path, cycle_time_s: float | None = None) -> GaitSpec:
    """Load a gait from YAML (knot table) or CSV (sampled angles), by file extension.

    A normalised lab table (a ``percent`` column, or a ``samples`` key in YAML) goes through
    :func:`.gait_import.load_table`; what the import noticed is in ``GaitSpec.notes``.
    """
    from .gait_import import is_normalised_table, load_table

    path = Path(path)
    if is_normalised_table(path):
        spec, issues = load_table(path, cycle_time_s=cycle_time_s)
        return dataclasses.replace(spec, notes=tuple(str(i) for i in issues), splines={})
    if path.suffix.lower() == ".csv":
        return load_gait_csv(path, cycle_time_s=cycle_time_s)
    return load_config(path, "gait", lambda data: gait_from_mapping(data, cycle_time_s))


def load_gait_csv(path: str | Path, *, cycle_time_s: float | None = None,
                  stride_length_m: float = 0.78, sample_dt_s: float = 0.04,
                  flat_foot_fraction: float = 0.75,
                  double_support_fraction: float = 1.0) -> GaitSpec:
    """Load sampled joint angles (e.g. motion capture) from CSV.

    Columns: ``time_s`` and ``right_<joint>_deg`` for hip, knee, ankle, mtp, optionally the
    ``left_`` ones (else the left leg mirrors the right half a cycle later). One cycle, time
    from 0, uniformly sampled: the cycle is the last time plus one step. ``cycle_time_s`` plays
    it over another cycle time (times scaled), as for a YAML gait.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        raise FileNotFoundError(f"gait CSV not found: {path}") from None
    if not rows:
        raise ValueError(f"{path}: no data rows")
    cols = set(rows[0])
    mirror = not any(c.startswith("left_") for c in cols)
    knots: dict[str, list[float]] = {}
    for c in sorted(cols):
        vals = []
        for i, r in enumerate(rows):
            try:
                vals.append(float(r[c]))
            except (TypeError, ValueError):
                raise ValueError(f"{path}: row {i + 2}, column {c!r}: not a number: {r[c]!r}") from None
        knots[c] = vals
    t = np.asarray(knots.get("time_s", []), dtype=float)
    if t.size < 2:
        raise ValueError(f"{path}: needs a 'time_s' column with at least 2 rows")
    data = {
        "cycle_time_s": float(t[-1] + (t[-1] - t[-2])),
        "sample_dt_s": sample_dt_s,
        "stride_length_mm": stride_length_m * 1e3,
        "flat_foot_fraction": flat_foot_fraction,
        "double_support_fraction": double_support_fraction,
        "mirror_left": mirror,
        "knots": knots,
        "source": f"CSV {path.name}",
    }
    try:
        return gait_from_mapping(data, cycle_time_s=cycle_time_s)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
