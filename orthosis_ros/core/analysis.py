"""One call from configs to every quantity of the paper: the pipeline the CLI, GA and nodes share.

``analyze_gait(body, gait, mechanism)`` evaluates the gait, its world kinematics, the joint
torques, power and energy, the ZMP and DBM, and the geared four-bar for both knees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import fourbar as fb
from .body import BodyModel
from .closure import close_double_support
from .dynamics import energy, inverse_dynamics
from .gait import GaitSamples, GaitSpec, evaluate_gait, sample_times
from .rollover import evaluate_rollover
from .kinematics import JOINTS, Kinematics, forward_kinematics
from .zmp import dynamic_balance_margin, support_polygon, zmp_x

__all__ = [
    "COPPER_LOSS_K_W_PER_NM2",
    "MotorPower",
    "motor_power",
    "KneeDrive",
    "GaitAnalysis",
    "analyze_gait",
    "KNEE_COLUMNS",
    "gait_samples",
]

#: Paper eq. 10, K = 0.025 [13]: copper loss K tau^2, i.e. R / k_t^2 in W / (N m)^2.
COPPER_LOSS_K_W_PER_NM2 = 0.025
KNEE_COLUMNS = {"right": JOINTS.index("right_knee"), "left": JOINTS.index("left_knee")}


@dataclass(frozen=True)
class MotorPower:
    """Power of a motor delivering ``torque`` at ``speed`` (arrays (N,) or (P, N)).

    Notes
    -----
    Paper eq. 10 adds the integral of the loss (an energy, J) to the power tau omega (W). Here the
    copper loss is a power, ``P_loss = K tau^2`` (W), the electrical power is
    ``P_el = tau omega + K tau^2`` and the energy is its time integral. Without regeneration the
    drive cannot take energy back, so ``energy_no_regen_j`` integrates ``max(P_el, 0)``.
    """

    mechanical_w: NDArray
    copper_loss_w: NDArray
    electrical_w: NDArray
    energy_j: NDArray  # cumulative, same shape as the power
    energy_no_regen_j: NDArray


def _cumtrapz(y: NDArray, t: NDArray) -> NDArray:
    dt = np.diff(t)
    inc = 0.5 * (y[..., 1:] + y[..., :-1]) * dt
    return np.concatenate([np.zeros(y.shape[:-1] + (1,)), np.cumsum(inc, axis=-1)], axis=-1)


def motor_power(torque_nm: NDArray, speed_rad_s: NDArray, t_s: NDArray,
                k_w_per_nm2: float = COPPER_LOSS_K_W_PER_NM2) -> MotorPower:
    """Mechanical, copper-loss and electrical power and cumulative energy over time ``t_s``."""
    if not np.isfinite(k_w_per_nm2) or k_w_per_nm2 < 0:
        raise ValueError(f"copper-loss constant K must be >= 0, got {k_w_per_nm2!r}")
    torque = np.asarray(torque_nm, dtype=float)
    mech = torque * np.asarray(speed_rad_s, dtype=float)
    loss = k_w_per_nm2 * torque**2
    el = mech + loss
    t = np.asarray(t_s, dtype=float)
    return MotorPower(mech, loss, el, _cumtrapz(el, t), _cumtrapz(np.maximum(el, 0.0), t))


@dataclass(frozen=True)
class KneeDrive:
    """One knee driven directly (without the mechanism) and through the geared four-bar."""

    side: str
    knee_torque_nm: NDArray
    knee_power_w: NDArray
    direct: MotorPower  # a motor on the knee axis: torque tau_knee, speed q'_knee
    mechanism: fb.FourBarKinematics | None
    geared: MotorPower | None  # the pinion motor
    saving: fb.TorqueSaving | None


@dataclass(frozen=True)
class GaitAnalysis:
    samples: GaitSamples
    kinematics: Kinematics
    torque_nm: NDArray  # (N, 8), JOINTS order
    joint_power_w: NDArray  # (N, 8), tau q'
    kinetic_j: NDArray
    potential_j: NDArray
    grf_n: NDArray
    zmp_x_m: NDArray
    zmp_from_grf_x_m: NDArray
    support_min_x_m: NDArray
    support_max_x_m: NDArray
    dbm_m: NDArray
    stability_margin_m: float
    knees: dict[str, KneeDrive]

    @property
    def stable(self) -> NDArray:
        return self.dbm_m >= self.stability_margin_m

    @property
    def t(self) -> NDArray:
        return self.samples.t


def gait_samples(body: BodyModel, gait: GaitSpec, t: NDArray | float, *,
                 close: bool = True) -> GaitSamples:
    """The gait at times ``t`` (s) with its feet on the floor, for either contact model.

    Paper contact: :func:`.gait.evaluate_gait`, then (``close``) the closed double-support loop
    (:func:`.closure.close_double_support`); ``close=False`` gives the table's own angles, what
    ``gait/reference`` carries and the plant and the monitor follow. Rollover contact:
    :func:`.rollover.evaluate_rollover`, whose legs keep the table's angles in double support
    (there is no loop to close), so ``close`` makes no difference; its samples carry the root
    toe's motion (``base``), the support polygon and the feet's contact patches.
    """
    if gait.contact_model == "rollover":
        return evaluate_rollover(body, gait, t)[0]
    g = evaluate_gait(gait, t)
    return close_double_support(body, g) if close else g


def analyze_gait(body: BodyModel, gait: GaitSpec, mechanism: fb.FourBarDesign | None = None,
                 t: NDArray | None = None, *, stability_margin_m: float = 0.02,
                 copper_loss_k: float = COPPER_LOSS_K_W_PER_NM2) -> GaitAnalysis:
    """Evaluate everything over times ``t`` (default: one cycle at the gait's sample step)."""
    if t is None:
        t = sample_times(gait)
    g = gait_samples(body, gait, t)
    kin = forward_kinematics(body, g.q, g.qd, g.qdd, g.stance_right, g.root, base=g.base)
    dyn = inverse_dynamics(body, kin, g.stance_right, g.double_support, g.front_root,
                           rear_share=g.rear_share, foot_patches_x_m=g.foot_patches_x_m)
    kinetic, potential = energy(body, kin)
    z = zmp_x(body, kin)
    if g.support_x_m is not None:
        lo, hi = g.support_x_m[:, 0], g.support_x_m[:, 1]
    else:
        lo, hi = support_polygon(body, g.contact, g.root[:, 0], g.front_root[:, 0])
    dbm = dynamic_balance_margin(z, lo, hi)
    knees: dict[str, KneeDrive] = {}
    for side, col in KNEE_COLUMNS.items():
        tau = dyn.torque_nm[:, col]
        direct = motor_power(tau, g.qd[:, col], g.t, copper_loss_k)
        mech = geared = saving = None
        if mechanism is not None:
            mech = fb.analyze(mechanism, g.q[:, col], g.qd[:, col], g.qdd[:, col], tau)
            geared = motor_power(mech.pinion_torque_nm, mech.pinion_speed_rad_s, g.t, copper_loss_k)
            saving = fb.torque_saving(tau, mech.pinion_torque_nm)
        knees[side] = KneeDrive(side, tau, direct.mechanical_w, direct, mech, geared, saving)
    return GaitAnalysis(
        samples=g,
        kinematics=kin,
        torque_nm=dyn.torque_nm,
        joint_power_w=dyn.torque_nm * g.qd,
        kinetic_j=kinetic,
        potential_j=potential,
        grf_n=dyn.grf_n,
        zmp_x_m=z,
        zmp_from_grf_x_m=dyn.zmp_from_grf_x_m,
        support_min_x_m=lo,
        support_max_x_m=hi,
        dbm_m=dbm,
        stability_margin_m=float(stability_margin_m),
        knees=knees,
    )
