"""The driver's own safety logic (pure, no rclpy): the last line of defence before the motors.

:class:`DriverGuard` sits between whatever commands the knee drives (the dynamics node over DDS,
or the single-process real-time loop) and the motors. It owns the limits: every command passes
through it, every period, on the driver's own clock (the caller passes ``now_s``; nothing here
reads a clock). What it enforces:

* **Limits.** The applied knee torque is clamped to ``knee_torque_limit_nm`` and to the pinion
  torque and current limits *through the present transmission ratio*
  (``|tau_knee| <= min(knee limit, pinion cap / |d knee / d pinion|)``; the pinion clamp alone let
  216-365 N m reach the knee where the ratio is small). The pinion cap keeps a margin below the
  current limit (``current_margin``), and a measured current *at or over* the limit trips
  (``>=``: a clamp at exactly the limit could never trip ``>``).
* **Watchdog on its own clock.** :meth:`DriverGuard.watchdog` (and every :meth:`step`) trips
  when the command, the reference or the monitor's heartbeat is older than ``stale_s`` at two
  calls at least half a period apart (after a stall of the process the caller's timer can run
  before the inputs already queued are taken); the caller runs it on a timer, so it fires
  when no input comes at all. Each input's watchdog is armed by its first message.
* **Heartbeat deadman.** The monitor's heartbeat carries a sequence number and its level; a
  heartbeat older than ``stale_s``, a sequence that does not increase, or a level of
  ``STOP_ASSIST``/``DE_ENERGISE`` trips. The driver enforces STOP_ASSIST and DE_ENERGISE itself:
  it does not rely on the controller obeying them.
* **Writer identity.** The caller reports a writer it does not expect (:meth:`writer_fault`);
  that is a fault of its own, named in :attr:`detail`.
* **Latch.** A trip latches (:attr:`latched`) until :meth:`reset`, which is refused unless
  every one of the guard's own conditions has been clear for ``reset_holdoff_s``.
* **Graded reaction** (a limp knee drops a wearer standing on it):

  - faults of the control chain (stale, foreign or invalid input, a lost or hung monitor, the
    monitor's STOP_ASSIST, its DE_ENERGISE for a reason that is not the actuator's): ``HOLD``,
    a local impedance hold at the knee angle measured when the fault came,
    ``tau = s (Kp (q_hold - q) - Kd q')`` within the limits; the scale ``s`` ramps from 1 to
    0 over ``ramp_s`` while the wearer is in double support (paused in single support), then
    ``RELEASED`` (zero torque);
  - faults of the actuator itself (over-current, encoder non-finite or stuck, measured motion
    inconsistent with the applied torque, winding over-temperature, the monitor's DE_ENERGISE
    for such a reason), or a hold that is impossible (no valid angle): ``OFF`` at once;
  - the end of the gait (:meth:`finish`) is a state, not a fault: the same hold and ramp to
    zero torque, nothing latched.

* **Motion against torque** (:class:`TorqueResidual`, with a model of the knee rows given at
  construction): a discrete generalized-momentum residual (De Luca's observer) of each knee
  the model can judge, ``r = what the measured motion says the knee received - what the
  driver applied``; ``|r|`` over ``residual_bound_nm`` for ``residual_steps`` steps running
  trips ``torque_residual``, an actuator fault (a stuck, offset or slipping encoder, or a
  transmission whose torque does not reach the knee). The wearer's own muscle torque is in
  ``r`` too: the bound is set above what normal walking gives (the README's measurement), and
  the check is armed only once the guard has assisted for ``residual_settle_s`` running (in
  a hold the wearer's torque against it, on a limp knee their whole load, and for seconds
  after either their pull back onto their path, are not bounded by that measurement).

Before its first valid heartbeat the guard applies nothing (``STANDBY``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property
from typing import NamedTuple

from .speed_limit import derate, step_text
from .torque_residual import TorqueResidual

__all__ = ["GuardMode", "GuardConfig", "GuardOutput", "DriverGuard", "TorqueResidual",
           "ACTUATOR_FAULTS", "MONITOR_ACTUATOR_REASONS", "MONITOR_WARN_REASONS", "stale_limit_s",
           "LEVEL_OK", "LEVEL_WARN", "LEVEL_STOP_ASSIST", "LEVEL_DE_ENERGISE"]

# the monitor's levels (orthosis_ros.control.safety.SafetyLevel), as the heartbeat carries them
LEVEL_OK, LEVEL_WARN, LEVEL_STOP_ASSIST, LEVEL_DE_ENERGISE = 0, 1, 2, 3


class GuardMode(IntEnum):
    """What the driver applies; the order is the severity."""

    ASSIST = 0  # the command, within the limits
    STANDBY = 1  # not yet armed by a valid heartbeat: zero torque
    HOLD = 2  # impedance hold at the angle of the fault, ramped to zero in double support
    RELEASED = 3  # the hold's ramp is done: zero torque
    OFF = 4  # de-energised at once: zero torque


#: the guard's own faults that de-energise at once (the actuator itself)
ACTUATOR_FAULTS = frozenset({"over_current", "encoder_non_finite", "encoder_stuck",
                             "over_temperature", "torque_residual"})
#: monitor stops that hold only while their condition does (control.safety.UNLATCHED): the
#: driver holds the knee then and assists again when they clear, latching nothing
MONITOR_PASSING_REASONS = frozenset({"phase_unconfident"})
#: monitor reasons that mean the actuator (or its sensing) is faulty: DE_ENERGISE at once
MONITOR_ACTUATOR_REASONS = frozenset({"over_current", "non_finite", "over_speed",
                                      "encoder_stuck", "applied_over_torque"})
#: a heartbeat's reasons that latch nothing new: the monitor stops only for this driver
_OWN_REASONS = frozenset({"driver_latched", "awaiting_driver"})
#: the monitor's warnings (control.safety's WARN-level conditions) never stop by themselves:
#: beside a passing stop, or the driver's own latch, they latch nothing
MONITOR_WARN_REASONS = frozenset({"dbm_warn"})
_PASSING_OR_OWN = MONITOR_PASSING_REASONS | _OWN_REASONS | MONITOR_WARN_REASONS


def stale_limit_s(rate_hz: float, periods: int = 15, floor_s: float = 0.02) -> float:
    """The stale-input limit: ``periods`` control periods, never less than ``floor_s``.

    15 periods and 20 ms: the watchdog, run once a period and confirming a stale input at its
    next look, then reaches the safe state within ``periods + 2`` periods (17 <= 20) at every
    rate up to 500 Hz (at 1 kHz the 20 ms floor binds: 22 periods); the 20 ms floor is there
    for stalls of 10-20 ms of a descheduled process on a loaded 2-core machine (the 5 min
    soaks here, at a load of 15-20, still tripped: see the README's safety section).
    """
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    return max(floor_s, periods / rate_hz)


@dataclass(frozen=True)
class GuardConfig:
    """Limits and reaction of :class:`DriverGuard` (SI units)."""

    rate_hz: float = 100.0
    knee_torque_limit_nm: float = 300.0
    pinion_torque_limit_nm: float = 20.0
    current_limit_a: float = 40.0
    torque_constant_nm_per_a: float = 0.5
    #: the pinion cap stays this fraction of the current limit, so a clamped command never
    #: reads as an over-current (which trips at the limit)
    current_margin: float = 0.95
    stale_periods: int = 15
    stale_floor_s: float = 0.02
    hold_kp_nm_per_rad: float = 400.0
    hold_kd_nm_s_per_rad: float = 20.0
    ramp_s: float = 0.5
    stuck_steps: int = 5
    stuck_reference_speed_rad_s: float = 0.2
    winding_limit_c: float = 120.0
    reset_holdoff_s: float = 1.0
    #: the motion-against-torque check (:class:`TorqueResidual`): trips when the residual's
    #: magnitude is over the bound (N m) for this many steps running; the observer's gain is a
    #: first-order cut-off (Hz). See the README for how the bound was measured.
    residual_bound_nm: float = 80.0
    residual_steps: int = 3
    residual_cutoff_hz: float = 40.0
    #: ... judged only after this long of assist running (s): after a hold or a stop the
    #: wearer's knee is off their own path and their torque pulls it back for seconds
    residual_settle_s: float = 3.0
    #: the motor's speed at the pinion (rad/s): the drivers pass the motor and gearhead's of
    #: ``config/optimizer.yaml`` (the optimiser's and the design check's, one source,
    #: :func:`orthosis_ros.control.drive.guard_config`); inf: none. Torque that would drive the
    #: pinion faster is derated linearly over the last ``speed_derate_share`` of it, to 0 at
    #: the limit, as a motor's own torque-speed line falls (:meth:`DriverGuard.step`)
    pinion_speed_limit_rad_s: float = math.inf
    speed_derate_share: float = 0.05

    def __post_init__(self) -> None:
        for name in ("rate_hz", "knee_torque_limit_nm", "pinion_torque_limit_nm",
                     "current_limit_a", "torque_constant_nm_per_a", "ramp_s",
                     "stale_floor_s", "winding_limit_c", "residual_bound_nm",
                     "residual_cutoff_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"GuardConfig.{name} must be finite and > 0, got {v!r}")
        if not 0.0 < self.current_margin <= 1.0:
            raise ValueError(f"GuardConfig.current_margin must be in (0, 1], got "
                             f"{self.current_margin!r}")
        for name in ("hold_kp_nm_per_rad", "hold_kd_nm_s_per_rad", "reset_holdoff_s",
                     "residual_settle_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"GuardConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.stale_periods < 1 or self.stuck_steps < 2:
            raise ValueError("GuardConfig.stale_periods must be >= 1 and stuck_steps >= 2")
        if not (self.pinion_speed_limit_rad_s > 0 and not math.isnan(
                self.pinion_speed_limit_rad_s)):
            raise ValueError(f"GuardConfig.pinion_speed_limit_rad_s must be > 0, got "
                             f"{self.pinion_speed_limit_rad_s!r}")
        if not 0.0 < self.speed_derate_share < 1.0:
            raise ValueError(f"GuardConfig.speed_derate_share must be in (0, 1), got "
                             f"{self.speed_derate_share!r}")
        if not (isinstance(self.residual_steps, int) and self.residual_steps >= 1):
            raise ValueError(f"GuardConfig.residual_steps must be an int >= 1, got "
                             f"{self.residual_steps!r}")

    @cached_property  # the config is frozen: computed once, read every period
    def stale_s(self) -> float:
        """Inputs (command, reference, heartbeat) older than this trip (s)."""
        return stale_limit_s(self.rate_hz, self.stale_periods, self.stale_floor_s)

    @cached_property
    def pinion_cap_nm(self) -> float:
        """Largest pinion torque ever applied (N m): the torque limit and, with the margin,
        the current limit."""
        return min(self.pinion_torque_limit_nm,
                   self.current_margin * self.current_limit_a * self.torque_constant_nm_per_a)


class GuardOutput(NamedTuple):
    """One period's output of :meth:`DriverGuard.step` (a named tuple: built every period,
    it costs a fraction of a frozen dataclass's ``__init__``)."""

    knee_torque_nm: tuple[float, float]
    pinion_torque_nm: tuple[float, float]
    current_a: tuple[float, float]
    mode: GuardMode
    knee_cap_nm: tuple[float, float]  # the knee torque limit in force (through the ratio)


class DriverGuard:
    """Per-period safety logic of a knee driver; see the module notes.

    Every method takes the driver's clock ``now_s`` (monotonic seconds). Call :meth:`command`,
    :meth:`reference`, :meth:`heartbeat` as inputs arrive, :meth:`watchdog` on a timer of the
    driver's own, and :meth:`step` once per period for the torque to apply, then
    :meth:`measured` with what the drive measured.
    """

    def __init__(self, config: GuardConfig | None = None, rows=None) -> None:
        self.config = config or GuardConfig()
        #: the motion-against-torque check, with the knees' rows ``rows(k, q, qd)`` (see
        #: :class:`TorqueResidual`); None without a model
        self.residual = None if rows is None else TorqueResidual(
            rows, self.config.residual_cutoff_hz)
        self._res_over = 0
        #: the most steps running the residual has been over its bound (a trip at
        #: ``residual_steps``): the persistence's margin, in the diagnostics
        self.residual_longest_over = 0
        #: the residual's margin (N m, against the bound): its largest ``|r|`` less the
        #: allowances, where (tick, time scale, uncertainty), and the largest level it held for
        #: ``residual_steps`` judged steps running (what trips at the bound)
        self.residual_largest_excess_nm, self.residual_largest_excess_at = -math.inf, None
        self.residual_held_excess_nm, self._res_last, self._res_step = -math.inf, [], None
        #: steps with torque derated at the motor's speed; the largest pinion speed seen (rad/s)
        self.speed_limited_steps, self.max_pinion_speed_rad_s = 0, 0.0
        self._assist_since: float | None = None  # when the present run of ASSIST began
        self.latched: dict[str, bool] = {}  # reason -> de-energises at once
        self.detail: dict[str, str] = {}  # reason -> what was seen (writer names, ages)
        self.active: set[str] = set()  # the guard's own conditions seen since the last step
        self.last_active_s = -math.inf  # when one of them last held
        self.armed = False  # a valid OK heartbeat has come
        self.finished = False
        self.command_nm = (0.0, 0.0)
        self.last_command_s = self.last_reference_s = self.last_heartbeat_s = None
        self.heartbeat_seq: int | None = None
        self.reset_count: int | None = None
        self.monitor_level = LEVEL_OK
        self.monitor_passing_stop = False  # a stop for MONITOR_PASSING_REASONS only
        self.hold_q: tuple[float, float] | None = None
        self.scale = 1.0
        self._stuck = 0
        self._suspect: dict[str, float] = {}  # stale input -> when first seen stale
        #: the largest age each watched input had at a watchdog call while the gait ran (s):
        #: the stale-input margin against ``config.stale_s`` (in the driver's diagnostics;
        #: after the gait's end the shutdown's silence is not counted)
        self.max_age_s: dict[str, float] = {}
        self._last_q: tuple[float, float] | None = None
        self.mode = GuardMode.STANDBY
        self.reset_message = ""

    # faults ----------------------------------------------------------------------------------
    def trip(self, now_s: float, reason: str, actuator: bool | None = None,
             detail: str = "") -> None:
        """Latch ``reason`` (an own condition: it also holds off a reset)."""
        act = reason in ACTUATOR_FAULTS if actuator is None else actuator
        self.latched[reason] = self.latched.get(reason, False) or act
        if detail:
            self.detail[reason] = detail
        self.active.add(reason)
        self.last_active_s = now_s

    def writer_fault(self, now_s: float, topic: str, writer: str) -> None:
        """A writer the system does not expect on ``topic`` (``writer`` names it)."""
        self.trip(now_s, "foreign_writer", False, f"{topic}: {writer}")

    # inputs ----------------------------------------------------------------------------------
    def command(self, now_s: float, knee_torque_nm) -> None:
        """A knee torque command (2,) from the expected writer."""
        t0, t1 = float(knee_torque_nm[0]), float(knee_torque_nm[1])
        if not (math.isfinite(t0) and math.isfinite(t1)):
            self.trip(now_s, "invalid_command", False, f"non-finite {t0!r}, {t1!r}")
            return
        lim = self.config.knee_torque_limit_nm
        if abs(t0) > lim or abs(t1) > lim:
            self.trip(now_s, "invalid_command", False,
                      f"{t0:.1f}, {t1:.1f} N m over the {lim:g} N m knee limit")
        self.command_nm = (t0, t1)
        self.last_command_s = now_s

    def reference(self, now_s: float) -> None:
        """A reference tick from the expected writer."""
        self.last_reference_s = now_s

    def finish(self, now_s: float, finished: bool = True) -> None:
        """The gait has ended (a state, not a fault): hold, then ramp to zero torque; with
        ``finished`` False, a new gait has started (the inputs are judged again from now)."""
        if not finished and self.finished:
            self.last_command_s = self.last_reference_s = None  # re-armed by the first ones
            self.command_nm = (0.0, 0.0)  # never the last gait's command
        self.finished = finished

    def heartbeat(self, now_s: float, seq: int, level: int, reasons=(),
                  reset_count: int = 0) -> None:
        """The monitor's heartbeat: sequence number, level, reasons, resets accepted so far."""
        if self.heartbeat_seq is not None and seq <= self.heartbeat_seq:
            self.trip(now_s, "heartbeat_sequence", False,
                      f"sequence {seq} after {self.heartbeat_seq}")
            return
        self.heartbeat_seq = seq
        self.last_heartbeat_s = now_s
        self.monitor_level = int(level)
        if reasons:
            # a stop only for this driver's latch: nothing new (one with warnings only: latched)
            rs = set(reasons)
            own = bool(rs - MONITOR_WARN_REASONS) and rs - MONITOR_WARN_REASONS <= _OWN_REASONS
            passing = (level == LEVEL_STOP_ASSIST and bool(MONITOR_PASSING_REASONS & rs)
                       and rs <= _PASSING_OR_OWN)
        else:  # the heartbeat of every clean evaluation: the same result, no sets built
            own, passing = True, False
        self.monitor_passing_stop = passing
        if level >= LEVEL_STOP_ASSIST and not own and not passing:
            actuator = level >= LEVEL_DE_ENERGISE and bool(
                MONITOR_ACTUATOR_REASONS.intersection(reasons))
            name = "monitor_de_energise" if level >= LEVEL_DE_ENERGISE else "monitor_stop"
            self.latched[name] = self.latched.get(name, False) or actuator
            self.detail[name] = ",".join(reasons)
        elif not self.armed:
            self.armed = True
        if self.reset_count is None:
            self.reset_count = reset_count
        elif reset_count > self.reset_count:
            self.reset_count = reset_count
            if level <= LEVEL_WARN or own:
                self.reset(now_s, monitor_ok=True)

    def watchdog(self, now_s: float) -> None:
        """Trip on inputs older than ``stale_s`` (each armed by its first message); run on a
        timer of the driver's own, so it fires when nothing comes at all."""
        limit = self.config.stale_s
        # the heartbeat is judged once commands come (before, nothing is applied to hold)
        # and while torque can be applied
        mode = self.mode
        self._stale("heartbeat_lost", self.last_heartbeat_s
                    if mode is not GuardMode.RELEASED and mode is not GuardMode.OFF
                    and self.last_command_s is not None else None, now_s, limit)
        if not self.finished:
            self._stale("stale_command", self.last_command_s, now_s, limit)
            self._stale("stale_reference", self.last_reference_s, now_s, limit)

    def _stale(self, name: str, t: float | None, now_s: float, limit: float) -> None:
        """One watched input of :meth:`watchdog`, last seen at ``t`` (None: not armed)."""
        if t is None:
            if self._suspect:
                self._suspect.pop(name, None)
            return
        age = now_s - t
        if not self.finished and age > self.max_age_s.get(name, 0.0):
            self.max_age_s[name] = age
        if age <= limit:
            if self._suspect:
                self._suspect.pop(name, None)
            return
        # seen stale at two calls half a period apart: after a stall of the process,
        # the caller's timer may run before the inputs already queued are taken
        first = self._suspect.setdefault(name, now_s)
        if now_s - first >= 0.5 / self.config.rate_hz:
            self.trip(now_s, name, False, f"{age:.3f} s old (limit {limit:.3f} s)")

    def measured(self, now_s: float, current_a, winding_c=None) -> None:
        """What the drive measured after a step: trips at or over the current limit (and on a
        winding over its temperature limit)."""
        cfg = self.config
        lim = cfg.current_limit_a
        c0, c1 = float(current_a[0]), float(current_a[1])
        # NaN fails every comparison: not (abs(NaN) < lim) trips
        if not (abs(c0) < lim and abs(c1) < lim and math.isfinite(c0) and math.isfinite(c1)):
            self.trip(now_s, "over_current", True, f"{c0:.2f}, {c1:.2f} A (limit {lim:g} A)")
        if winding_c is not None and any(float(w) >= cfg.winding_limit_c
                                         for w in winding_c):
            self.trip(now_s, "over_temperature", True,
                      f"winding at {max(winding_c):.1f} C")

    def observe(self, now_s: float, qd, dt_s: float) -> None:
        """The knee rates (2,) rad/s the encoders measured after a step of ``dt_s`` (s): the
        motion against the torque applied in it (:class:`TorqueResidual`). Over
        ``residual_bound_nm`` for ``residual_steps`` steps running trips ``torque_residual``
        (an actuator fault: de-energise at once)."""
        res = self.residual
        r = None if res is None else res.end(qd, dt_s)
        if r is None:
            return
        cfg = self.config
        # over the bound above the wearer's expected share (0 at assist 1: the driver applies
        # what the gait requires; at assist 0.5 a false trip mid-stance once dropped the wearer)
        # and above the model's own phase sensitivity at the reference's time scale (0 on
        # the table's clock: drive.knee_model's notes)
        # and above its sensitivity to the cadence's uncertainty (0 without one)
        allow, phase, cad = res.allowance_nm, res.phase_allowance_nm, res.cadence_allowance_nm
        excess = max((abs(x) - a - p - c for x, a, p, c in zip(r, allow, phase, cad)
                      if math.isfinite(x)), default=-math.inf)
        if excess > self.residual_largest_excess_nm:
            self.residual_largest_excess_nm = excess
            self.residual_largest_excess_at = self._res_step
        # the trip's own measure: the largest level held by residual_steps steps running
        last = self._res_last = (self._res_last + [excess])[-cfg.residual_steps:]
        if len(last) == cfg.residual_steps:
            self.residual_held_excess_nm = max(self.residual_held_excess_nm, min(last))
        over = excess > cfg.residual_bound_nm
        self._res_over = self._res_over + 1 if over else 0
        self.residual_longest_over = max(self.residual_longest_over, self._res_over)
        if self._res_over >= cfg.residual_steps:
            shown = ", ".join("-" if not math.isfinite(x) else f"{x:+.1f}" for x in r)
            self.trip(now_s, "torque_residual", True,
                      f"measured motion inconsistent with the applied torque: residual "
                      f"{shown} N m over the {cfg.residual_bound_nm:g} N m bound for "
                      f"{self._res_over} steps (judged above the wearer's expected share "
                      f"{allow[0]:.1f}, {allow[1]:.1f} N m"
                      + (f" and the model's phase sensitivity {phase[0]:.1f}, "
                         f"{phase[1]:.1f} N m" if any(phase) else "")
                      + (f" and cadence sensitivity {cad[0]:.1f}, {cad[1]:.1f} N m"
                         if any(cad) else "") + ")")

    # output ----------------------------------------------------------------------------------
    def _encoder(self, now_s, q, reference_qd) -> bool:
        """False (and a trip) on a non-finite or stuck encoder."""
        q0, q1 = float(q[0]), float(q[1])
        if not (math.isfinite(q0) and math.isfinite(q1)):
            self.trip(now_s, "encoder_non_finite", True, f"read {q0!r}, {q1!r}")
            return False
        moving = reference_qd is not None and max(
            abs(float(x)) for x in reference_qd) > self.config.stuck_reference_speed_rad_s
        if moving and self._last_q is not None and (q0, q1) == self._last_q:
            self._stuck += 1
        else:
            self._stuck = 0
        self._last_q = (q0, q1)
        if self._stuck >= self.config.stuck_steps - 1:
            self.trip(now_s, "encoder_stuck", True,
                      f"unchanged for {self._stuck + 1} steps while the reference moves")
            return False
        return True

    def level(self) -> GuardMode:
        """The mode the latch and the states call for (before the hold's ramp)."""
        if any(self.latched.values()):
            return GuardMode.OFF
        if self.latched or self.finished:
            return GuardMode.HOLD
        if not self.armed or self.last_command_s is None:  # no heartbeat or no command yet
            return GuardMode.STANDBY
        return GuardMode.ASSIST

    def step(self, now_s: float, q, qd, ratio, double_support: bool,
             reference_qd=None, tick: int | None = None,
             time_scale: float | None = None,
             time_scale_uncertainty: float | None = None,
             phase_uncertainty_ticks: float | None = None) -> GuardOutput:
        """The torque to apply this period.

        ``q``, ``qd``: the encoder's knee angles (rad) and rates (rad/s), (2,); ``ratio``: the
        present d knee / d pinion of each knee; ``double_support``: the wearer stands on both
        feet (the hold's ramp runs only then); ``reference_qd``: the reference knee rates, for
        the stuck-encoder check; ``tick``: the row of the model (the table's tick) for the
        motion-against-torque check (:meth:`observe` after the step; None: not judged);
        ``time_scale``: the cadence the reference carries over the table's, when its phase is
        an estimate's (None: the table's own clock; see :class:`TorqueResidual`);
        ``time_scale_uncertainty``, ``phase_uncertainty_ticks``: how far the wearer's cadence
        and phase (ticks) may be from them (the estimator's, :class:`TorqueResidual`).
        """
        self.watchdog(now_s)
        encoder_ok = self._encoder(now_s, q, reference_qd)
        cfg = self.config
        mode = self.level()
        if mode == GuardMode.ASSIST and self.monitor_passing_stop:
            mode = GuardMode.HOLD  # no assist while it holds, nothing latched
        if mode == GuardMode.HOLD and not encoder_ok:
            mode = GuardMode.OFF  # nothing to hold against
        # the two knees written out (plain floats; the same operations as a loop over them)
        lim, pcap = cfg.knee_torque_limit_nm, cfg.pinion_cap_nm
        r0, r1 = float(ratio[0]), float(ratio[1])
        a0, a1 = abs(r0), abs(r1)
        # no valid ratio: the pinion limit cannot be carried to the knee (cap 0)
        cap0 = min(lim, pcap / a0) if math.isfinite(a0) and a0 > 0 else 0.0
        cap1 = min(lim, pcap / a1) if math.isfinite(a1) and a1 > 0 else 0.0
        if mode == GuardMode.ASSIST:
            self.hold_q, self.scale = None, 1.0
            t0, t1 = self.command_nm
        elif mode == GuardMode.HOLD:
            if self.hold_q is None:
                self.hold_q = (float(q[0]), float(q[1]))
                self.scale = 1.0
            if double_support:
                self.scale = max(0.0, self.scale - 1.0 / (cfg.rate_hz * cfg.ramp_s))
            if self.scale <= 0.0:
                mode = GuardMode.RELEASED
                t0 = t1 = 0.0
            else:
                sc, kp, kd = self.scale, cfg.hold_kp_nm_per_rad, cfg.hold_kd_nm_s_per_rad
                h0, h1 = self.hold_q
                t0 = sc * (kp * (h0 - float(q[0])) - kd * float(qd[0]))
                t1 = sc * (kp * (h1 - float(q[1])) - kd * float(qd[1]))
        else:
            t0 = t1 = 0.0
        if mode == GuardMode.OFF or mode == GuardMode.STANDBY:
            self.hold_q = None
        t0, t1 = float(t0), float(t1)
        k0 = max(-cap0, min(cap0, t0)) if math.isfinite(t0) else 0.0
        k1 = max(-cap1, min(cap1, t1)) if math.isfinite(t1) else 0.0
        if cfg.pinion_speed_limit_rad_s < math.inf:
            k0, k1 = self._speed_derate(k0, k1, qd, a0, a1)
        p0 = k0 * r0 if cap0 > 0 else 0.0
        p1 = k1 * r1 if cap1 > 0 else 0.0
        kt = cfg.torque_constant_nm_per_a
        knee = (k0, k1)
        if self.residual is not None:
            # judged while assisting only, and once assist has run ``residual_settle_s``:
            # holding, released or off, the wearer's torque against the hold or on a limp
            # knee, and for seconds after it their torque pulling the knee back onto their own
            # path, are not bounded by what normal walking gives
            if mode != GuardMode.ASSIST:
                self._assist_since = None
            elif self._assist_since is None:
                self._assist_since = now_s
            if mode == GuardMode.ASSIST and now_s - self._assist_since >= cfg.residual_settle_s \
                    and tick is not None and encoder_ok \
                    and math.isfinite(float(qd[0])) and math.isfinite(float(qd[1])):
                self.residual.begin(tick, q, qd, knee, time_scale, time_scale_uncertainty,
                                    phase_uncertainty_ticks)
                self._res_step = (tick, time_scale, time_scale_uncertainty)
            else:
                self.residual.clear()
                self._res_over, self._res_last = 0, []
        self.mode = mode
        if self.active:
            self.last_active_s = now_s
            self.active = set()
        return GuardOutput(knee, (p0, p1), (p0 / kt, p1 / kt), mode, (cap0, cap1))

    def _speed_derate(self, k0: float, k1: float, qd, a0: float, a1: float
                      ) -> tuple[float, float]:
        """The knee torques with what would drive a pinion past the motor's speed taken out
        (:func:`orthosis_ros.control.speed_limit.derate`), counted in
        :attr:`speed_limited_steps`."""
        cfg = self.config
        k0, k1, speed, limited = derate(k0, k1, qd, a0, a1, cfg.pinion_speed_limit_rad_s,
                                        cfg.speed_derate_share)
        self.max_pinion_speed_rad_s = max(self.max_pinion_speed_rad_s, speed)
        self.speed_limited_steps += limited
        return k0, k1

    # reset -----------------------------------------------------------------------------------
    def reset(self, now_s: float, monitor_ok: bool = False) -> tuple[bool, str]:
        """Clear the latch if every own condition has been clear for ``reset_holdoff_s`` and
        the monitor's heartbeat is OK (``monitor_ok``: the monitor has just reset, and stops
        only because of this latch)."""
        if self.active:
            self.last_active_s = now_s
        clear_s = now_s - self.last_active_s
        holdoff = self.config.reset_holdoff_s
        if clear_s < holdoff:
            own = sorted(r for r in self.latched if not r.startswith("monitor"))
            self.reset_message = (f"refused: conditions clear for {max(clear_s, 0.0):.2f} s of "
                                  f"the {holdoff:g} s hold-off ({', '.join(own) or 'active'})")
            return False, self.reset_message
        if self.monitor_level >= LEVEL_STOP_ASSIST and not monitor_ok:
            self.reset_message = "refused: the monitor's heartbeat is not OK"
            return False, self.reset_message
        before = sorted(self.latched)
        self.latched, self.detail = {}, {}
        self.hold_q, self.scale, self._stuck = None, 1.0, 0
        self._res_over, self._res_last = 0, []
        if self.residual is not None:
            self.residual.clear()
        self.reset_message = f"reset from {', '.join(before) or 'nothing latched'}"
        return True, self.reset_message

    def residual_summary(self) -> str:
        """``p50=..,p99=..,p999=..,max=..,n=..,longest_over=..,excess=..;bound=..``: the
        distribution of the motion-against-torque residual's ``|r|`` so far (N m), the most
        steps running it was over the bound, its largest reading less the allowances (what is
        judged against the bound), and the bound; empty without a model (the drivers'
        ``/diagnostics`` value ``residual_nm``)."""
        res = self.residual
        if res is None:
            return ""
        p50, p99, p999 = res.quantiles()
        return (f"p50={p50:.2f},p99={p99:.2f},p999={p999:.2f},max={res.max_abs_nm:.2f},"
                f"n={res.n},longest_over={self.residual_longest_over},"
                f"excess={self.residual_largest_excess_nm:.2f},"
                f"excess_at={step_text(self.residual_largest_excess_at)},"
                f"held_excess={self.residual_held_excess_nm:.2f};"
                f"bound={self.config.residual_bound_nm:g}")

    def speed_summary(self) -> str:
        """``max=..,limited_steps=..;limit=..``: the largest pinion speed the encoders gave so
        far and the steps with torque derated at the motor's speed (rpm), and the limit (the
        drivers' ``/diagnostics`` value ``pinion_speed_rpm``)."""
        rpm = 30.0 / math.pi
        return (f"max={self.max_pinion_speed_rad_s * rpm:.1f},"
                f"limited_steps={self.speed_limited_steps};"
                f"limit={self.config.pinion_speed_limit_rad_s * rpm:.1f}")

    def reasons(self) -> tuple[str, ...]:
        """The latched reasons, sorted."""
        return tuple(sorted(self.latched))
