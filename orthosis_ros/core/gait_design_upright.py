"""Design of the upright reduced-range gait (``config/gait_upright.yaml``): heel strike, rollover.

The crouch gait of :mod:`.gait_design` (``config/gait_reduced.yaml``) keeps the paper's contact:
the stance foot lands flat and holds the knee at 35-49 deg. This gait keeps what the paper gives
(8 s cycle, 780 mm stride, a knee range inside the paper's four-bar) and walks as people do, with
the rollover contact model (:mod:`.rollover`): the front foot strikes with its heel and rolls
flat, the rear heel rises over the front foot's loading and the rear foot leaves from its toe, and
stance is more than half the cycle.

One step (half a cycle, the stance foot's heel strike at ``t = 0`` on ``x = 0``), built in
Cartesian space and turned into joint angles by two-link inverse kinematics (knee forward), so
the two legs agree on the body in double support by construction:

* stance foot: heel rocker from pitch ``heel_strike_deg`` (toe up) to flat by
  ``foot_flat_fraction`` of double support, a quintic ease with zero rate at both ends; then flat
  for the rest of the step;
* other foot: heel rise about its MTP joint over double support (toe flat on the floor) to
  ``toe_off_deg`` at toe-off, then swing: its ankle eases from where it left to where it strikes
  one stride ahead, with a clearance bump, the pitch eases from heel-up to toe-up and the toe
  back into line with the foot;
* hip: x through its position and speed at heel strike, toe-off and mid single support
  (quintic Hermite pieces, zero acceleration at the knots: C2, one step per step time); its
  height on the circle of ``stance_knee_deg``'s reach about the loaded ankle, eased from the
  rear ankle's circle to the front one's across heel strike; the trunk leans by ``lean_deg``
  plus one harmonic of the step; the swing ankle is held within ``swing_knee_min_deg``'s reach.

The defaults were found by ``benchmarks/design_upright_gait.py`` (Nelder-Mead over every
parameter but the cycle, the stride, the knot step and the blend delay, on a 10 ms grid through
every knot and event): the largest minimum DBM with the orthosis's mass, under penalties steep
enough to act as limits: the stance knee over 19.6 deg from heel strike to the other heel
strike, the pinion over 130 rpm on the grid, the four-bar's dead-point margin under 2.5 deg,
any knee under 12 or over 52 deg, the hip out of a leg's reach, the swing foot under 15 mm in
mid-swing, a footprint sliding or a landing foot off the floor, the trunk swinging more than
+-6 deg or leaning more than 15 deg, and the stance knee past 20 deg in pre-swing carrying more
than 0.3 of the peak knee torque. It started from the first design (DBM 23.2 mm) with the hip
moved back at heel strike, forward at toe-off, a longer double support, a steeper heel strike
and the lean's harmonic turned to be least before heel strike (the physics: at this pace the
ZMP is nearly the centre of mass's projection, and in single support that must stay over the
one 260 mm foot with the margin, so most of the step is crossed in double support); the swing
bump was lowered by hand on the way (47.6 -> 37 mm: the pinion 137.4 -> 134.0 rpm) before the
last search. ``test/test_gait_upright.py`` holds the result on a 1 ms grid: DBM 41.8 mm,
stance knee 19.41 deg to the other heel strike, pinion 122.1 rpm between the samples.
The Akima knots are the inverse kinematics of the plan, written every ``knot_dt_s`` plus the
contact switches.
Run ``python -m orthosis_ros.core.gait_design_upright`` to rewrite the YAML.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .body import BodyModel
from .gait_design import _bump, _ease  # the same easing and bump as the crouch gait's designer

__all__ = ["UprightGaitDesign", "step_plan", "knot_table", "write_gait_yaml", "GAIT_FILE"]

#: Where the gait is written, relative to the repository's ``config/``.
GAIT_FILE = "gait_upright.yaml"


@dataclass(frozen=True)
class UprightGaitDesign:
    """Parameters of the upright gait (SI lengths and seconds, angles in degrees)."""

    cycle_time_s: float = 8.0
    stride_length_m: float = 0.78
    # of the cycle, each side: stance = 0.5 + this. The centre of mass must cross most of the
    # 390 mm step here: in single support it stays over the one 260 mm foot with the margin
    double_support_fraction: float = 0.1651
    foot_flat_fraction: float = 0.8284  # of double support: the heel rocker's end
    heel_strike_deg: float = 31.346  # foot pitch (toe up) at heel strike
    toe_off_deg: float = 42.3889  # heel-up pitch at toe-off
    toe_clearance_m: float = 0.0338  # ankle-path bump in swing
    # hip x (step frame) and its speed at heel strike, toe-off and mid single support; quintic
    # Hermite pieces between them with zero acceleration at the knots (C2), one step per step
    hip_x_strike_m: float = -0.2098
    hip_v_strike_m_s: float = 0.116
    hip_x_toe_off_m: float = 0.0046
    hip_v_toe_off_m_s: float = 0.2254
    hip_mid_fraction: float = 0.536  # of the step, where the mid single-support knot sits
    hip_x_mid_m: float = 0.0999
    hip_v_mid_m_s: float = 0.0355
    stance_knee_deg: float = 17.1806  # the hip rides at this knee flexion over the stance ankle
    swing_lift_m: float = 0.0382  # ankle lift in early swing (the knee flexes as the foot leaves)
    # the swing ankle's forward progress is ease(tau ** this): above 1 it reaches forward late,
    # which slows the knee's extension in terminal swing near the four-bar's dead point
    swing_timing: float = 1.6606
    hip_blend_s: float = 1.662  # the hip moves from one leg's circle to the other's over this
    hip_blend_delay_s: float = 0.0  # centred this long after heel strike
    # the swing ankle is kept within this knee's reach (the four-bar's dead point is at 10.24)
    swing_knee_min_deg: float = 14.4493
    # trunk forward from the vertical, plus one harmonic of the step (+-6.0 deg): least, 2.2
    # deg, just before heel strike (the centre of mass back over the stance foot while the
    # swing leg reaches forward), most, 14.2 deg, early in single support
    lean_deg: float = 8.2078
    lean_cos_deg: float = -5.3897
    lean_sin_deg: float = 2.5675
    knot_dt_s: float = 0.02
    notes: tuple[str, ...] = field(default=(), compare=False)

    @property
    def step_time_s(self) -> float:
        return self.cycle_time_s / 2

    @property
    def step_length_m(self) -> float:
        return self.stride_length_m / 2

    @property
    def double_support_s(self) -> float:
        """Double support (heel strike to the other foot's toe-off), s, on the whole ms: the
        toe-off knot is written to the ms, and the gait's event must fall on it (a toe-off
        0.2 ms before the knot that ends the heel rise put the ZMP 40 mm outside the foot)."""
        return round(self.double_support_fraction * self.cycle_time_s, 3)

    @property
    def foot_flat_s(self) -> float:
        """End of the heel rocker after heel strike, s, on the whole ms (a knot sits there)."""
        return round(self.foot_flat_fraction * self.double_support_s, 3)

    @property
    def double_support_events_fraction(self) -> float:
        """Double support as the fraction of the cycle the gait's events carry."""
        return self.double_support_s / self.cycle_time_s




def _rot(v: tuple[float, float], a: NDArray) -> NDArray:
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]], axis=-1)


def _u(a: NDArray) -> NDArray:
    return np.stack([np.cos(a), np.sin(a)], axis=-1)


def _quintic_hermite(t: NDArray, t0: float, t1: float, x0: float, v0: float, x1: float,
                     v1: float) -> NDArray:
    """The quintic through (x0, v0, 0) at t0 and (x1, v1, 0) at t1 (acceleration zero)."""
    h = t1 - t0
    s = (t - t0) / h
    h00 = 1 - 10 * s**3 + 15 * s**4 - 6 * s**5
    h10 = s - 6 * s**3 + 8 * s**4 - 3 * s**5
    h01 = 10 * s**3 - 15 * s**4 + 6 * s**5
    h11 = -4 * s**3 + 7 * s**4 - 3 * s**5
    return h00 * x0 + h10 * h * v0 + h01 * x1 + h11 * h * v1


def hip_path(d: UprightGaitDesign, t: NDArray) -> tuple[NDArray, NDArray]:
    """Hip x (N,) in the step frame and the trunk's forward lean (N,) in rad.

    Quintic Hermite pieces through the hip's position and speed at heel strike (t = 0),
    toe-off and mid single support, with zero acceleration there (C2); the next heel strike is
    one step ahead at the same speed, so the path is periodic with one step per step time.
    """
    Th = d.step_time_s
    w = 2 * np.pi / Th
    knots = [(0.0, d.hip_x_strike_m, d.hip_v_strike_m_s),
             (d.double_support_s, d.hip_x_toe_off_m, d.hip_v_toe_off_m_s),
             (d.hip_mid_fraction * Th, d.hip_x_mid_m, d.hip_v_mid_m_s),
             (Th, d.hip_x_strike_m + d.step_length_m, d.hip_v_strike_m_s)]
    tm = np.mod(t, Th)
    x = np.zeros_like(tm)
    for (t0, x0, v0), (t1, x1, v1) in zip(knots, knots[1:]):
        m = (tm >= t0) & (tm < t1)
        x = np.where(m, _quintic_hermite(tm, t0, t1, x0, v0, x1, v1), x)
    x = x + d.step_length_m * np.floor_divide(t, Th)
    lean = np.deg2rad(d.lean_deg + d.lean_cos_deg * np.cos(w * t) + d.lean_sin_deg * np.sin(w * t))
    return x, lean


def _hip_height(body: BodyModel, d: UprightGaitDesign, x: NDArray, t: NDArray,
                ankle_stance: NDArray, ankle_other: NDArray, ankle_landing: NDArray) -> NDArray:
    """Hip height: on the circle of the stance knee's reach about the loaded ankle.

    In single support the hip rides at the hip-ankle distance of ``stance_knee_deg`` over the
    stance ankle (a stiff-legged inverted pendulum). Across each heel strike it moves from the
    rear ankle's circle to the front one's by a quintic ease over ``hip_blend_s`` centred on the
    strike, or ``hip_blend_delay_s`` after it (zero rate at both ends), so the height is C2 and
    periodic; before the strike the
    front circle is the one about where the swing ankle will land.
    """
    ls, lt = body.shank.length_m, body.thigh.length_m
    k = math.radians(d.stance_knee_deg)
    reach = math.sqrt(ls**2 + lt**2 + 2 * ls * lt * math.cos(k))

    def circle(a: NDArray) -> NDArray:
        dx = np.minimum(np.abs(x - a[..., 0]), 0.999 * reach)
        return a[..., 1] + np.sqrt(reach**2 - dx**2)

    W, c = d.hip_blend_s, d.hip_blend_delay_s
    w0 = _ease((t - c) / W + 0.5)  # the strike at t = 0: rear (other) -> front (stance)
    w1 = _ease((t - c - d.step_time_s) / W + 0.5)  # the next strike, onto the landing point
    c_st = circle(ankle_stance)
    return c_st + (w0 - 1.0) * (c_st - circle(ankle_other)) + w1 * (circle(ankle_landing) - c_st)


def _feet(body: BodyModel, d: UprightGaitDesign, t: NDArray):
    """Ankle (N, 2), foot pitch (N,) and MTP angle (N,) of the stance and the other foot."""
    fg = body.foot_geometry
    u_a = fg.heel_to_ankle_m
    u_m = fg.sole_length_m - fg.toe_length_m
    h_a = fg.ankle_height_m
    Ds = d.step_length_m
    tds = d.double_support_s
    bh, bt = math.radians(d.heel_strike_deg), math.radians(d.toe_off_deg)
    # stance foot: heel rocker about the heel at x = 0, then flat
    p_st = bh * (1 - _ease(t / d.foot_flat_s))
    ankle_st = _rot((u_a, h_a), p_st)
    mtp_st = np.zeros_like(t)
    # other foot: heel rise about its MTP joint at u_m - Ds, toe flat; then swing
    mtp_x = u_m - Ds
    rise = t < tds
    p_rise = -bt * _ease(t / tds)
    ankle_rise = np.array([mtp_x, 0.0]) + _rot((u_a - u_m, h_a), p_rise)
    a0 = np.array([mtp_x, 0.0]) + _rot((u_a - u_m, h_a), np.array(-bt))
    a1 = np.array([Ds, 0.0]) + _rot((u_a, h_a), np.array(bh))
    tau = (t - tds) / (d.step_time_s - tds)
    e = _ease(np.clip(tau, 0.0, 1.0) ** d.swing_timing)[:, None]
    lift = d.toe_clearance_m * _bump(tau) + d.swing_lift_m * _bump(tau / 0.6)
    ankle_sw = a0 + (a1 - a0) * e + np.stack([np.zeros_like(t), lift], axis=1)
    p_sw = -bt + (bh + bt) * _ease(tau)
    ankle_o = np.where(rise[:, None], ankle_rise, ankle_sw)
    p_o = np.where(rise, p_rise, p_sw)
    mtp_o = np.where(rise, -p_rise, bt * (1 - _ease(tau)))
    return (ankle_st, p_st, mtp_st), (ankle_o, p_o, mtp_o)


def _within_reach(body: BodyModel, d: UprightGaitDesign, ankle: NDArray, hip: NDArray,
                  t: NDArray) -> NDArray:
    """The swing ankle, its x held (smoothly) within the reach of ``swing_knee_min_deg`` of
    the hip: the foot follows the hip in early swing and reaches forward no sooner than the
    leg allows in terminal swing. Before toe-off (heel rise) it is returned unchanged."""
    ls, lt = body.shank.length_m, body.thigh.length_m
    k = math.radians(d.swing_knee_min_deg)
    reach = math.sqrt(ls**2 + lt**2 + 2 * ls * lt * math.cos(k))
    dy = np.minimum(hip[:, 1] - ankle[:, 1], 0.999 * reach)
    span = np.sqrt(reach**2 - dy**2)
    soft = 0.003  # m: a smooth (C-infinity) minimum and maximum
    x = -soft * np.logaddexp(-ankle[:, 0] / soft, -(hip[:, 0] + span) / soft)
    x = soft * np.logaddexp(x / soft, (hip[:, 0] - span) / soft)
    swing = t >= d.double_support_s
    return np.stack([np.where(swing, x, ankle[:, 0]), ankle[:, 1]], axis=1)


def _leg_ik(body: BodyModel, ankle: NDArray, hip: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Absolute shank and thigh angles (knee forward) and the hip-ankle reach used (0..1)."""
    ls, lt = body.shank.length_m, body.thigh.length_m
    v = hip - ankle
    dist = np.hypot(v[:, 0], v[:, 1])
    reach = dist / (ls + lt)
    c = np.clip((ls**2 + dist**2 - lt**2) / (2 * ls * dist), -1.0, 1.0)
    th_shank = np.arctan2(v[:, 1], v[:, 0]) - np.arccos(c)
    knee = ankle + ls * _u(th_shank)
    w = hip - knee
    return th_shank, np.arctan2(w[:, 1], w[:, 0]), reach


def step_plan(body: BodyModel, d: UprightGaitDesign, t: NDArray
              ) -> tuple[NDArray, NDArray, NDArray, float]:
    """Joint angles (rad) of the stance leg and the other leg over one step, (N, 4) each.

    Columns hip, knee, ankle, mtp; ``t`` in ``[0, step_time_s)``. Also the trunk's lean (N,)
    and the largest hip-ankle distance over the leg's full length (>= 1: out of reach).
    """
    t = np.asarray(t, dtype=float)
    x, lean = hip_path(d, t)
    feet = _feet(body, d, t)
    fg = body.foot_geometry
    landing = np.array([d.step_length_m, 0.0]) + _rot((fg.heel_to_ankle_m, fg.ankle_height_m),
                                                      np.array(math.radians(d.heel_strike_deg)))
    hip = np.stack([x, _hip_height(body, d, x, t, feet[0][0], feet[1][0], landing)], axis=1)
    th_hat = np.pi / 2 - lean
    th0 = body.foot_geometry.flat_foot_angle_rad
    legs = []
    reach = 0.0
    feet = (feet[0], (_within_reach(body, d, feet[1][0], hip, t), feet[1][1], feet[1][2]))
    for ankle, pitch, mtp in feet:
        th_shank, th_thigh, r = _leg_ik(body, ankle, hip)
        reach = max(reach, float(np.max(r)))
        th_foot = th0 + pitch
        legs.append(np.stack([th_thigh - th_hat, th_thigh - th_shank,
                              th_foot - th_shank + np.pi / 2 - th0, mtp], axis=1))
    return legs[0], legs[1], lean, reach


def knot_table(body: BodyModel, d: UprightGaitDesign
               ) -> tuple[NDArray, NDArray, NDArray, float]:
    """Knot times over one cycle, the right leg's angles (K, 4), the trunk lean (K,), reach."""
    Th = d.step_time_s
    t = np.arange(0.0, Th - 1e-9, d.knot_dt_s)
    # knots at the contact switches (toe-off, foot flat), and none of the grid's within half a
    # spacing of them: Akima's slopes blow up on a piece much shorter than its neighbours
    corners = np.array([d.double_support_s, d.foot_flat_s])
    near = np.min(np.abs(t[:, None] - corners[None, :]), axis=1) < 0.5 * d.knot_dt_s
    t = np.unique(np.round(np.concatenate([t[~near], corners]), 9))
    stance, other, lean, reach = step_plan(body, d, t)
    return (np.concatenate([t, t + Th]), np.concatenate([stance, other]),
            np.concatenate([lean, lean]), reach)


def gait_mapping(body: BodyModel, d: UprightGaitDesign) -> dict:
    """The gait as the mapping :func:`.gait.gait_from_mapping` reads."""
    t, q, lean, _ = knot_table(body, d)
    deg = np.rad2deg(q)
    knots = {"time_s": [round(float(x), 3) for x in t],
             "trunk_lean_deg": [round(float(x), 6) for x in np.rad2deg(lean)]}
    for i, j in enumerate(("hip", "knee", "ankle", "mtp")):
        knots[f"right_{j}_deg"] = [round(float(x), 6) for x in deg[:, i]]
    f = d.double_support_events_fraction
    return {
        "source": ("orthosis_ros.core.gait_design_upright.UprightGaitDesign() with "
                   "config/body.yaml"),
        "designed_by": repr(replace(d, notes=())),
        "cycle_time_s": d.cycle_time_s,
        "sample_dt_s": 0.04,
        "stride_length_mm": round(1e3 * d.stride_length_m, 3),
        "contact_model": "rollover",
        "load_sharing": "smooth",
        "events": {"left_toe_off": f, "left_heel_strike": 0.5, "right_toe_off": 0.5 + f},
        "mirror_left": True,
        "knots": knots,
    }


def write_gait_yaml(body: BodyModel, d: UprightGaitDesign, path: str | Path) -> None:
    """Write the knot table of ``d`` as a rollover gait YAML."""
    m = gait_mapping(body, d)
    f = d.double_support_events_fraction
    lines = [
        "# Upright reduced-range gait (generated by orthosis_ros.core.gait_design_upright;",
        "# edit the design there and regenerate rather than editing the numbers by hand).",
        "# Rollover contact:",
        f"# right heel strike at 0, left toe-off at {f * d.cycle_time_s:g} s, left heel strike at "
        f"{d.step_time_s:g} s, right toe-off at {(0.5 + f) * d.cycle_time_s:g} s",
        f"# (stance {100 * (0.5 + f):.0f} % of the cycle); the left leg mirrors the right half a "
        "cycle later.",
        "# Degrees, zero in quiet standing: hip and knee flexion, ankle dorsiflexion, mtp (toe)",
        "# extension, trunk lean forward from the vertical.",
    ]
    for key in ("source", "designed_by"):
        lines.append(f"{key}: \"{m[key]}\"")
    for key in ("cycle_time_s", "sample_dt_s", "stride_length_mm", "contact_model",
                "load_sharing", "mirror_left"):
        v = m[key]
        lines.append(f"{key}: {str(v).lower() if isinstance(v, bool) else v}")
    ev = m["events"]
    lines.append("events: {" + ", ".join(f"{k}: {ev[k]:g}" for k in ev) + "}")
    lines.append("knots:")
    for k, v in m["knots"].items():
        fmt = "{:.3f}" if k == "time_s" else "{:.6f}"
        lines.append(f"  {k}: [" + ", ".join(fmt.format(x) for x in v) + "]")
    Path(path).write_text("\n".join(lines) + "\n")


def _design_dict(d: UprightGaitDesign) -> dict:
    return {k: v for k, v in asdict(d).items() if k != "notes"}


if __name__ == "__main__":  # pragma: no cover
    from .body import load_body

    root = Path(__file__).resolve().parents[2]
    body = load_body(root / "config" / "body.yaml")
    write_gait_yaml(body, UprightGaitDesign(), root / "config" / GAIT_FILE)
    print("wrote", root / "config" / GAIT_FILE)
