"""A simulated wearer: walks the configured gait at a cadence of their own, seen by the sensors.

The wearer's gait phase ``phi`` (cycles) advances at their cadence, not at the controller's
clock. A :class:`CadenceSchedule` gives the cadence as a factor of the gait's nominal one
(``1 / cycle_time_s`` strides per second) over time: constant, steps, ramps, a stop (factor 0)
and a start again. On top of it each stride ``i`` has its own factor ``1 + e_i`` (stride-to-stride
variability, ``e_i`` normal with the configured coefficient of variation, drawn from the seeded
generator passed in), so

    dphi/dt = (1 + e_floor(phi)) f(t) / T_nominal.

Every joint follows the time-scaled gait (:mod:`orthosis_ros.core.time_scaling`): angles
``q(phi)``, rates ``q'(phi) phi'``. The knees, as in the driver's :class:`KneePlant`, are
integrated under the applied torque (device plus the wearer's own), with the reference time-scaled.

The orthosis's sensors, each with white noise, quantisation (rounding to the least significant
bit) and a pure delay:

* the two knee encoders (angle; rate by the encoder's own differencing is left to the reader);
* a thigh IMU on the right thigh: sagittal angle from the vertical (flexion positive) and its
  rate (the gyro's sagittal axis);
* heel and toe switches under each foot, from the gait's contact phases.

Contact phases (:mod:`orthosis_ros.core.gait`): within each half cycle (fraction ``l``), the
stance foot has heel and toe down for ``l < flat_foot_fraction``, then the toe only; the swing
foot is off the floor until ``l >= double_support_fraction``, when it lands flat (heel strike,
heel and toe down). The right heel strikes at ``phi = 0.5 + ds / 2`` and the left at ``ds / 2``
(``ds`` the double-support fraction; with ``ds = 1`` at the start of the next half).

A rollover gait (:mod:`orthosis_ros.core.rollover`): the heels strike at phase 0 (right) and at
the left heel strike event; a heel switch is down while the heel is on the floor, a toe switch
while the MTP joint or the toe tip is (within 5 mm); the root toe's motion is time-scaled with the
joints' and the knees' rows come from the core (:func:`.plant.knee_rows_rolling`).

Pure numpy; imports the core and the plant, never the controller under test.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.analysis import gait_samples
from ..core.body import BodyModel
from ..core.gait import BaseMotion, GaitSpec, evaluate_gait
from ..core.kinematics import forward_kinematics
from ..core.rollover import CONTACT_TOLERANCE_M
from ..core.sample_knee_dynamics import SampleKneeDynamics
from ..core.time_scaling import KNEE_INDEX, PhaseTable, TimeScaledReference, phase_table
from .cadence import CadenceSchedule, parse_cadence_schedule
from .plant import KneePlant, knee_rows, knee_rows_rolling
from .wearer_plant import StampClock, WearerPlant

__all__ = [
    "CadenceSchedule",
    "parse_cadence_schedule",
    "SensorConfig",
    "WearerSensors",
    "Wearer",
    "WearerPlant",
    "StampClock",
    "contact_switches",
    "heel_strike_phases",
    "quantise",
]

_REF_N = 8000  # phase grid of the knees' reference in the fast path


def quantise(x, lsb: float):
    """Round to the nearest multiple of ``lsb`` (no rounding when ``lsb`` is 0)."""
    if lsb <= 0:
        return x
    return np.round(np.asarray(x, dtype=float) / lsb) * lsb


def heel_strike_phases(gait: GaitSpec) -> tuple[float, float]:
    """Gait phases (cycles, [0, 1)) of the right and the left heel strike."""
    if gait.contact_model == "rollover":
        return 0.0, float(gait.events["left_heel_strike"])
    ds = gait.double_support_fraction
    return ((0.5 + ds / 2) % 1.0, (ds / 2) % 1.0)


def _switches(body: BodyModel, g) -> NDArray[np.bool_]:
    """Foot switches (N, 4) of rollover gait samples ``g``: which sole points are down."""
    kin = forward_kinematics(body, g.q, g.qd, g.qdd, g.stance_right, g.root, base=g.base)
    out = np.empty((g.t.size, 4), dtype=bool)
    for col, side in ((0, "right"), (2, "left")):
        y = {pt: kin.points[f"{side}_{pt}"][:, 1] for pt in ("heel", "mtp", "tip")}
        out[:, col] = y["heel"] < CONTACT_TOLERANCE_M
        out[:, col + 1] = (y["mtp"] < CONTACT_TOLERANCE_M) | (y["tip"] < CONTACT_TOLERANCE_M)
    return out


def contact_switches(gait: GaitSpec, phase: NDArray | float, body: BodyModel | None = None
                     ) -> NDArray[np.bool_]:
    """Foot switches (N, 4) ``[heel_right, toe_right, heel_left, toe_left]`` at gait phases.

    Paper contact: from the contact phases (module notes). Rollover contact (needs ``body``):
    a heel switch is down while the heel is within :data:`.rollover.CONTACT_TOLERANCE_M` of the
    floor, a toe switch while the MTP joint or the toe tip is.
    """
    p = np.mod(np.atleast_1d(np.asarray(phase, dtype=float)), 1.0)
    if gait.contact_model == "rollover":
        if body is None:
            raise ValueError("contact_switches: a rollover gait needs the body (its feet)")
        return _switches(body, gait_samples(body, gait.with_cycle_time(1.0), p))
    half = np.round(p * 2, 9)
    right_stance = np.floor(half) % 2 == 0
    local = half - np.floor(half)
    ff, ds = gait.flat_foot_fraction, gait.double_support_fraction
    stance_heel = local < ff
    landed = local >= ds  # the swing foot is down (flat) in double support
    out = np.empty((p.size, 4), dtype=bool)
    for col, is_stance in ((0, right_stance), (2, ~right_stance)):
        out[:, col] = np.where(is_stance, stance_heel, landed)
        out[:, col + 1] = np.where(is_stance, True, landed)
    return out


@dataclass(frozen=True)
class SensorConfig:
    """Noise (standard deviation), quantisation (LSB) and delay of each sensor, SI."""

    encoder_noise_rad: float = 0.0
    encoder_lsb_rad: float = 2 * math.pi / 2**14  # a 14-bit absolute encoder
    encoder_delay_s: float = 0.001
    imu_angle_noise_rad: float = math.radians(0.5)
    imu_angle_lsb_rad: float = math.radians(0.01)
    imu_rate_noise_rad_s: float = math.radians(2.0)
    imu_rate_lsb_rad_s: float = math.radians(0.061)  # +-2000 deg/s on 16 bits
    imu_delay_s: float = 0.005
    contact_delay_s: float = 0.01

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"sensors.{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def ideal(cls) -> SensorConfig:
        """No noise, no quantisation, no delay."""
        return cls(**{k: 0.0 for k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class WearerSensors:
    """One sample of the orthosis's sensors at time ``t_s`` (what the controller may see)."""

    t_s: float
    knee_angle_rad: NDArray[np.float64]  # (2,) [right, left]
    thigh_angle_rad: float  # right thigh from the vertical, flexion positive
    thigh_rate_rad_s: float
    contacts: NDArray[np.bool_]  # (4,) heel_right, toe_right, heel_left, toe_left


@dataclass
class _Strides:
    """Per-stride factors and where each stride starts in schedule phase (lazily extended)."""

    cv: float
    rng: np.random.Generator | None
    start_s: list = field(default_factory=lambda: [0.0])
    factor: list = field(default_factory=list)

    def ensure(self, s: float) -> None:
        while self.start_s[-1] <= s:
            e = 0.0
            if self.cv > 0 and self.rng is not None:
                e = float(np.clip(self.rng.normal(0.0, self.cv), -3 * self.cv, 3 * self.cv))
            self.factor.append(1.0 + e)
            self.start_s.append(self.start_s[-1] + 1.0 / (1.0 + e))


def _pack_rollover(g) -> tuple[NDArray, dict]:
    """Every column of rollover gait samples ``g`` that a step interpolates, in one array:
    ``q, qd, qdd`` (0:24), the root toe's angle, rate, acceleration (24, 25, 26), its tip's
    velocity (27:29) and acceleration (29:31), the root tip (31:33), then the rear share and the
    feet's patches when the gait has them (their slices in the dict)."""
    b = g.base
    parts = [g.q, g.qd, g.qdd, b.angle[:, None], b.rate[:, None], b.acc[:, None], b.vel,
             b.acc_xy, g.root]
    cols = {"share": None, "patches": None}
    n = 33
    if g.rear_share is not None:
        parts.append(g.rear_share[:, None])
        cols["share"] = n
        n += 1
    if g.foot_patches_x_m is not None:
        parts.append(g.foot_patches_x_m.reshape(-1, 4))
        cols["patches"] = slice(n, n + 4)
    return np.ascontiguousarray(np.hstack(parts), dtype=float), cols


class Wearer:
    """The wearer's gait phase, the joint states, the knee plant and the sensors.

    Parameters
    ----------
    body, gait : the walking model and the configured gait (nominal cycle time).
    schedule : the wearer's cadence over time (default constant, nominal).
    stride_cv : stride-to-stride variability of the cadence (coefficient of variation).
    rng : random generator for the variability and the sensor noise (seed it to repeat).
    sensors : noise, quantisation and delay.
    phase0 : gait phase (cycles) at ``t = 0``.
    table : a precomputed :func:`orthosis_ros.core.time_scaling.phase_table` (else built).
    plant_kwargs : passed to :class:`KneePlant` (patient share and gains).
    exact_reference : the knees' reference state from the gait's splines at each step (as
        :meth:`KneePlant.step_core`; ~1 ms) instead of a fine phase grid interpolated
        linearly (:data:`_REF_N` points; angles within ~1e-7 rad).
    folded_rows : rollover contact: the knees' rows of a step by the core's equations folded
        per load case (:class:`orthosis_ros.core.sample_knee_dynamics.SampleKneeDynamics`,
        ~0.1 ms) instead of three to five evaluations of the vectorised core
        (:func:`.plant.knee_rows_rolling`, 0.5-1.5 ms); the same rows to rounding (tested).
    """

    def __init__(self, body: BodyModel, gait: GaitSpec, schedule: CadenceSchedule | None = None,
                 *, stride_cv: float = 0.0, rng: np.random.Generator | None = None,
                 sensors: SensorConfig | None = None, phase0: float = 0.0,
                 table: PhaseTable | None = None, plant_kwargs: dict | None = None,
                 exact_reference: bool = False, folded_rows: bool = True) -> None:
        if not (math.isfinite(stride_cv) and 0.0 <= stride_cv <= 0.2):
            raise ValueError(f"stride_cv must be in [0, 0.2], got {stride_cv!r}")
        self.body, self.gait = body, gait
        self.schedule = schedule or CadenceSchedule.constant(1.0)
        self.sensors = sensors or SensorConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.nominal_rate_hz = 1.0 / gait.cycle_time_s
        self.phase0 = float(phase0)
        self.table = table if table is not None else phase_table(body, gait)
        self._unit_gait = gait.with_cycle_time(1.0)
        self.exact_reference = bool(exact_reference)
        self._rolling = gait.contact_model == "rollover"
        self._switch_grid = self._roll_ref = self._roll_rows = None
        if self._rolling:
            # the feet's switches and the reference (root toe's motion included) on the phase
            # grid, interpolated linearly per step as the paper's gait is below
            grid = np.arange(_REF_N) / _REF_N
            self._roll_ref = gait_samples(body, self._unit_gait, grid)
            self._roll_double = self._roll_ref.double_support.tolist()  # a property: once
            self._switch_grid = _switches(body, self._roll_ref)
            if folded_rows:
                self._roll_pack = _pack_rollover(self._roll_ref)
                self._roll_stance = self._roll_ref.stance_right.tolist()
                self._roll_rows = SampleKneeDynamics(body)
        if not self.exact_reference and not self._rolling:
            # the gait (not loop-closed, as KneePlant's reference) on a fine phase grid for
            # the per-step path: linear interpolation instead of ~1 ms of splines a step
            grid = np.arange(_REF_N) / _REF_N
            g = evaluate_gait(self._unit_gait, grid)
            self._ref = (g.q, g.qd, g.qdd, g.stance_right, g.double_support)
        self.reference = TimeScaledReference(self.table)
        self._strides = _Strides(float(stride_cv), self.rng)
        self._plant_kwargs = dict(plant_kwargs or {})
        self.plant: KneePlant | None = None
        self._hist_t: list[float] = []
        self._hist_q: list[NDArray] = []
        self.t_s = 0.0

    # --- truth -----------------------------------------------------------------------------
    def _schedule_phase(self, t: NDArray) -> NDArray:
        return self.nominal_rate_hz * self.schedule.integral(t)

    def _stride_of(self, s: NDArray) -> NDArray:
        self._strides.ensure(float(np.max(s)) if np.size(s) else 0.0)
        starts = np.asarray(self._strides.start_s)
        return np.clip(np.searchsorted(starts, s, side="right") - 1, 0, starts.size - 2)

    def truth(self, t_s: float) -> tuple[float, float, float]:
        """Phase (cycles, not wrapped), phase rate (1/s) and phase acceleration (1/s^2) at one
        time ``t_s``, in plain floats (the per-tick path; the same as the array methods)."""
        integral, f, slope = self.schedule.at(t_s)
        s = max(self.nominal_rate_hz * integral, 0.0)
        st = self._strides
        st.ensure(s)
        i = min(max(bisect.bisect_right(st.start_s, s) - 1, 0), len(st.start_s) - 2)
        fac = st.factor[i]
        r0 = self.nominal_rate_hz
        return self.phase0 + i + (s - st.start_s[i]) * fac, fac * r0 * f, fac * r0 * slope

    def phase(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """The wearer's gait phase (cycles, not wrapped) at times ``t_s`` (s, >= 0)."""
        if np.ndim(t_s) == 0:
            return np.float64(self.truth(float(t_s))[0])
        s = np.maximum(self._schedule_phase(np.asarray(t_s, dtype=float)), 0.0)
        i = self._stride_of(s)
        starts = np.asarray(self._strides.start_s)
        fac = np.asarray(self._strides.factor)
        return self.phase0 + i + (s - starts[i]) * fac[i]

    def phase_rate(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """dphi/dt (strides per second) at ``t_s``."""
        if np.ndim(t_s) == 0:
            return np.float64(self.truth(float(t_s))[1])
        t = np.asarray(t_s, dtype=float)
        s = np.maximum(self._schedule_phase(t), 0.0)
        i = self._stride_of(s)  # extends the strides first
        fac = np.asarray(self._strides.factor)[i]
        return fac * self.nominal_rate_hz * self.schedule.factor(t)

    def phase_accel(self, t_s: NDArray | float) -> NDArray[np.float64]:
        """d^2phi/dt^2 (1/s^2) at ``t_s`` (zero at a step, whose impulse is left out)."""
        if np.ndim(t_s) == 0:
            return np.float64(self.truth(float(t_s))[2])
        t = np.asarray(t_s, dtype=float)
        s = np.maximum(self._schedule_phase(t), 0.0)
        i = self._stride_of(s)  # extends the strides first
        fac = np.asarray(self._strides.factor)[i]
        return fac * self.nominal_rate_hz * self.schedule.factor_rate(t)

    def thigh(self, t_s: NDArray | float) -> tuple[NDArray, NDArray]:
        """Right thigh angle from the vertical (rad) and its rate (rad/s), no sensor effects."""
        tb = self.table
        if np.ndim(t_s) == 0:
            phi, rate, _ = self.truth(float(t_s))
            x = (phi % 1.0) * tb.n
            k = int(x)
            w = x - k
            k %= tb.n
            k1 = (k + 1) % tb.n
            ang = (1 - w) * tb.thigh_angle_rad[k, 0] + w * tb.thigh_angle_rad[k1, 0]
            d = (1 - w) * tb.thigh_dangle_dphase[k, 0] + w * tb.thigh_dangle_dphase[k1, 0]
            return np.float64(ang), np.float64(d * rate)
        phi = np.mod(self.phase(t_s), 1.0)
        x = phi * tb.n
        k = np.minimum(x.astype(np.int64), tb.n - 1)
        w = x - k
        k1 = (k + 1) % tb.n
        ang = (1 - w) * tb.thigh_angle_rad[k, 0] + w * tb.thigh_angle_rad[k1, 0]
        d = (1 - w) * tb.thigh_dangle_dphase[k, 0] + w * tb.thigh_dangle_dphase[k1, 0]
        return ang, d * self.phase_rate(t_s)

    def contacts(self, t_s: NDArray | float) -> NDArray[np.bool_]:
        """True foot switches (N, 4) at ``t_s``."""
        if self._switch_grid is not None:  # rollover: the feet's heights on a phase grid
            x = np.mod(np.atleast_1d(np.asarray(self.phase(t_s), dtype=float)), 1.0)
            k = np.minimum((x * _REF_N).astype(np.int64), _REF_N - 1)
            return self._switch_grid[k]
        return contact_switches(self.gait, self.phase(t_s))

    def _rolling_row(self, phase: float, r: float, a: float):
        """The rollover gait at ``phase`` as one time-scaled sample: joint and root-toe rates
        ``x' r``, accelerations ``x'' r^2 + x' a`` (``r``, ``a`` the phase rate and
        acceleration)."""
        G = self._roll_ref
        x = phase * _REF_N
        k = int(x)
        w = x - k
        k %= _REF_N
        k1 = (k + 1) % _REF_N
        ds = self._roll_double
        if bool(G.stance_right[k1]) != bool(G.stance_right[k]) or ds[k1] != ds[k]:
            k1, w = k, 0.0  # no blending across a contact switch (the root changes)

        def lerp(v):
            return None if v is None else ((1 - w) * v[k] + w * v[k1])[None]

        b = G.base
        ang, rate, acc, vel, lin = (lerp(v) for v in (b.angle, b.rate, b.acc, b.vel, b.acc_xy))
        q, dq, d2q = lerp(G.q), lerp(G.qd), lerp(G.qdd)
        base = BaseMotion(ang, rate * r, acc * r * r + rate * a, vel * r, lin * r * r + vel * a)
        sl = slice(k, k + 1)
        return dataclasses.replace(
            G, t=G.t[sl], q=q, qd=dq * r, qdd=d2q * r * r + dq * a, base=base,
            stance_right=G.stance_right[sl], contact=G.contact[sl], root=lerp(G.root),
            front_root=G.front_root[sl], step_index=G.step_index[sl],
            cycle_fraction=G.cycle_fraction[sl], rear_share=lerp(G.rear_share),
            support_x_m=lerp(G.support_x_m), double_fraction=lerp(G.double_fraction),
            foot_patches_x_m=lerp(G.foot_patches_x_m))

    def _rolling_sample(self, phase: float, r: float, a: float) -> tuple:
        """:meth:`_rolling_row` as plain arrays from the packed grid (one interpolation of
        every column): ``q, qd, qdd`` (8,), the root toe's ``(angle, rate, acc, vel, acc_xy)``,
        ``root`` (2,), ``stance_right``, ``double``, the rear ``share`` (None: equal split)
        and the feet's ``patches`` (2, 2) or None; the same numbers."""
        P, cols = self._roll_pack
        x = phase * _REF_N
        k = int(x)
        w = x - k
        k %= _REF_N
        k1 = (k + 1) % _REF_N
        ds, sr = self._roll_double, self._roll_stance
        if sr[k1] != sr[k] or ds[k1] != ds[k]:
            k1, w = k, 0.0  # no blending across a contact switch (the root changes)
        v = (1 - w) * P[k] + w * P[k1]
        dq = v[8:16]
        rate, vel = v[25], v[27:29]
        base = (v[24], rate * r, v[26] * r * r + rate * a, vel * r,
                v[29:31] * r * r + vel * a)
        share = None if cols["share"] is None else float(v[cols["share"]])
        patches = None if cols["patches"] is None else v[cols["patches"]].reshape(2, 2)
        return (v[0:8].copy(), dq * r, v[16:24] * r * r + dq * a, base, v[31:33], sr[k], ds[k],
                share, patches)

    def knee_reference(self, t_s: float) -> tuple[float, ...]:
        """Time-scaled knee reference and required torque at ``t_s`` (see
        ``TimeScaledReference.at``)."""
        return self.reference.at(*self.truth(float(t_s)))

    # --- sensors ---------------------------------------------------------------------------
    def _noise(self, sd: float, shape=None):
        if sd <= 0:
            return 0.0 if shape is None else np.zeros(shape)
        return self.rng.normal(0.0, sd, shape)

    def sense_thigh(self, t_s: NDArray | float) -> tuple[NDArray, NDArray]:
        """Thigh IMU readings at ``t_s``: the truth ``imu_delay_s`` earlier, noisy, quantised."""
        c = self.sensors
        t = np.asarray(t_s, dtype=float)
        ang, rate = self.thigh(np.maximum(t - c.imu_delay_s, 0.0))
        ang = quantise(ang + self._noise(c.imu_angle_noise_rad, np.shape(ang)),
                       c.imu_angle_lsb_rad)
        rate = quantise(rate + self._noise(c.imu_rate_noise_rad_s, np.shape(rate)),
                        c.imu_rate_lsb_rad_s)
        return ang, rate

    def sense_contacts(self, t_s: NDArray | float) -> NDArray[np.bool_]:
        """Foot switches at ``t_s``: the truth ``contact_delay_s`` earlier."""
        t = np.asarray(t_s, dtype=float)
        return self.contacts(np.maximum(t - self.sensors.contact_delay_s, 0.0))

    def sense_knees(self, t_s: float) -> NDArray[np.float64]:
        """Knee encoders at ``t_s``: the plant's knees ``encoder_delay_s`` earlier (linear
        between recorded steps; the reference gait's knees when no plant runs)."""
        c = self.sensors
        td = max(float(t_s) - c.encoder_delay_s, 0.0)
        if self.plant is None or not self._hist_t:
            q = np.array(self.knee_reference(td)[:2])
        else:
            ht = self._hist_t
            if td <= ht[0]:
                q = self._hist_q[0]
            elif td >= ht[-1]:
                q = self._hist_q[-1]
            else:
                j = int(np.searchsorted(ht, td, side="right"))
                w = (td - ht[j - 1]) / (ht[j] - ht[j - 1])
                q = (1 - w) * self._hist_q[j - 1] + w * self._hist_q[j]
        return quantise(q + self._noise(c.encoder_noise_rad, 2), c.encoder_lsb_rad)

    def sense(self, t_s: float) -> WearerSensors:
        """Every sensor at ``t_s``."""
        ang, rate = self.sense_thigh(t_s)
        return WearerSensors(float(t_s), self.sense_knees(t_s), float(ang), float(rate),
                             self.sense_contacts(t_s)[0])

    # --- knees under torque ----------------------------------------------------------------
    def start_plant(self) -> KneePlant:
        """Create the knee plant at the wearer's state at ``t = 0`` and record it."""
        self.plant = KneePlant(self.body, self.gait, None,
                               t0_s=float(self.phase(0.0) % 1.0) * self.gait.cycle_time_s,
                               **self._plant_kwargs)
        self._record(0.0)
        return self.plant

    def _record(self, t: float) -> None:
        self._hist_t.append(t)
        self._hist_q.append(self.plant.q.copy())
        keep = max(4, int(math.ceil(self.sensors.encoder_delay_s / 1e-4)) + 8)
        if len(self._hist_t) > 4 * keep:
            del self._hist_t[:-keep], self._hist_q[:-keep]

    def _gait_at(self, phase: float):
        """Joint angles and their phase derivatives (8,) and the load case at ``phase``."""
        if self.exact_reference:
            g = evaluate_gait(self._unit_gait, phase)
            return (g.q[0].copy(), g.qd[0], g.qdd[0], bool(g.stance_right[0]),
                    bool(g.double_support[0]))
        q, qd, qdd, sr, ds = self._ref
        x = phase * _REF_N
        k = int(x)
        w = x - k
        k %= _REF_N
        k1 = (k + 1) % _REF_N
        return ((1 - w) * q[k] + w * q[k1], (1 - w) * qd[k] + w * qd[k1],
                (1 - w) * qdd[k] + w * qdd[k1], bool(sr[k]), bool(ds[k]))

    def step(self, dt_s: float, device_torque_nm) -> NDArray[np.float64]:
        """Advance the knees by ``dt_s`` from :attr:`t_s` under the device torque (2,) N m.

        The knees' rows of the equations of motion at the time-scaled reference state (as
        :meth:`KneePlant.step_core` at the gait's own time), the wearer's torque
        ``(1 - assist) tau_req + Kp (q_ref - q) + Kd (q'_ref - q')`` with ``tau_req`` the
        time-scaled required torque, semi-implicit Euler substeps. Returns the knee
        accelerations (2,) of the last substep.
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        if self.plant is None:
            self.start_plant()
        p = self.plant
        t = self.t_s
        phi, r, a = self.truth(t)
        # as KneePlant: the reference state is the gait itself (what gait/reference carries),
        # the required torque the closed-loop core's
        if self._roll_rows is not None:
            # rollover: the root toe's motion time-scaled too, the rows folded (as the core's)
            q, qd, qdd_ref, *sample = self._rolling_sample(phi % 1.0, r, a)
        elif self._rolling:
            # rollover: the root toe's motion time-scaled too, rows from the core (plant.py)
            row = self._rolling_row(phi % 1.0, r, a)
            q, qd, qdd_ref = row.q[0].copy(), row.qd[0].copy(), row.qdd[0]
        else:
            q, dq, d2q, stance_right, double = self._gait_at(phi % 1.0)
            qd = dq * r
            qdd_ref = d2q * r * r + dq * a
        q_ref, qd_ref = q[KNEE_INDEX].copy(), qd[KNEE_INDEX].copy()
        tau_req = np.array(self.reference.at(phi, r, a)[6:])
        if self._roll_rows is not None:  # the reference row and the measured knees
            A, c, solved = self._roll_rows.knee_rows_at(q, qd, qdd_ref, *sample, p.q, p.qd)
            solved = np.array(solved)
        else:
            q[KNEE_INDEX], qd[KNEE_INDEX] = p.q, p.qd
            if self._rolling:
                A, c, solved = knee_rows_rolling(self.body, row, q, qd)
            else:
                A, c, solved = knee_rows(self.body, p.chains, q, qd, qdd_ref, stance_right,
                                         double)
        device = np.asarray(device_torque_nm, dtype=float)
        n_sub = max(1, int(math.ceil(dt_s / p.max_substep_s - 1e-9)))
        h = dt_s / n_sub
        qdd_k = qdd_ref[KNEE_INDEX]
        A_inv = np.linalg.inv(A)  # held over the substeps, as KneePlant's M and h
        r_solved = int(np.argmax(solved))
        for _ in range(n_sub):
            patient = p.patient_share * tau_req + p.patient_kp * (q_ref - p.q) \
                + p.patient_kd * (qd_ref - p.qd)
            tau = device + patient
            loop = qdd_k + p.LOOP_KP * (q_ref - p.q) + p.LOOP_KD * (qd_ref - p.qd)
            if solved.all() or not self._rolling:
                acc = np.where(solved, A_inv @ (tau - c), loop)
            else:  # the loaded knee's row with the other held by the loop (KneePlant)
                acc = loop.copy()
                acc[r_solved] = (tau[r_solved] - c[r_solved]
                                 - A[r_solved, 1 - r_solved] * loop[1 - r_solved]) \
                    / A[r_solved, r_solved]
            p.qd = p.qd + h * acc
            p.q = p.q + h * p.qd
            q_ref = q_ref + h * qd_ref + 0.5 * h * h * qdd_k
            qd_ref = qd_ref + h * qdd_k
        p.applied_torque_nm = tau
        self.t_s = t + dt_s
        self._record(self.t_s)
        return acc
