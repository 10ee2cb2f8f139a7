"""MeasuredKneeDynamics' folded tick (issue 13) against the unfolded equations and the core.

``knee_rows`` and ``knee_torque`` fold each load case's constants into one product per tick
(``_fold_rows``). Two references at random measured knee states on every row of the paper gait
(``config/gait_reduced.yaml``) and of the rollover gait (``config/gait_upright.yaml``), each
with equal-split and smooth double support, rooted at the rear toe and (``root_at_load``, the
simulated plant's) at the loaded front toe:

- the unfolded per-chain equations of the class notes (``_knee_rows_unfolded``,
  ``_knee_torque_unfolded``, kept for this test only), both ``couple_slope`` settings, 1e-9 of
  the largest knee torque;
- the core's vectorised inverse dynamics (:func:`.dynamics.inverse_dynamics`, the path
  :func:`.knee_dynamics.core_knee_torque` takes on one sample) with the measured knees put into
  the reference rows, for every row rooted at the rear toe: the torque at the row's
  accelerations, and in single support and equal-split double support (where the torque is
  affine in the knee accelerations everywhere) the rows ``A`` from unit changes of the knee
  accelerations and ``c`` as the rest.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from orthosis_ros.core.analysis import gait_samples
from orthosis_ros.core.body import load_body
from orthosis_ros.core.dynamics import default_patches, inverse_dynamics
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.kinematics import forward_kinematics
from orthosis_ros.core.knee_dynamics import MeasuredKneeDynamics
from orthosis_ros.core.reference import KNEE_INDEX

CONFIG = Path(__file__).resolve().parents[1] / "config"
BODY = load_body(CONFIG / "body.yaml")
CASES = [(name, sharing) for name in ("gait_reduced.yaml", "gait_upright.yaml")
         for sharing in ("equal", "smooth")]


def samples(name: str, sharing: str):
    """The gait's rows over two cycles (both stance sides, every contact phase) at 100 Hz."""
    gait = dataclasses.replace(load_gait(CONFIG / name), load_sharing=sharing)
    t = np.arange(0.0, 2.0 * gait.cycle_time_s, 0.01)
    return gait_samples(BODY, gait, t)


def measured_knees(g, seed: int):
    """Random measured knee states about the reference rows: (n, 2) angles and rates."""
    rng = np.random.default_rng(seed)
    n = g.q.shape[0]
    return (g.q[:, KNEE_INDEX] + rng.normal(0.0, 0.2, (n, 2)),
            g.qd[:, KNEE_INDEX] + rng.normal(0.0, 2.0, (n, 2)))


def core_torques(g, q_knee, qd_knee, qdd_knee=None):
    """Core inverse dynamics' knee torques (n, 2) at the measured knees on every row (the feet
    on their reference footprints, the root toe with its reference motion)."""
    q, qd, qdd = g.q.copy(), g.qd.copy(), g.qdd.copy()
    q[:, KNEE_INDEX], qd[:, KNEE_INDEX] = q_knee, qd_knee
    if qdd_knee is not None:
        qdd[:, KNEE_INDEX] = qdd_knee
    kin = forward_kinematics(BODY, q, qd, qdd, g.stance_right, g.root, base=g.base)
    patches = g.foot_patches_x_m
    if g.rear_share is not None and patches is None:
        ref = forward_kinematics(BODY, g.q, g.qd, g.qdd, g.stance_right, g.root)
        patches = default_patches(BODY, ref, g.stance_right)
    dyn = inverse_dynamics(BODY, kin, g.stance_right, g.double_support, g.front_root,
                           rear_share=g.rear_share, foot_patches_x_m=patches)
    return dyn.torque_nm[:, KNEE_INDEX]


@pytest.mark.parametrize("root_at_load", [False, True], ids=["rear_root", "root_at_load"])
@pytest.mark.parametrize("name,sharing", CASES)
def test_folded_tick_equals_unfolded_equations(name, sharing, root_at_load):
    g = samples(name, sharing)
    dyn = MeasuredKneeDynamics(BODY, g, root_at_load=root_at_load)
    if root_at_load and name == "gait_upright.yaml" and sharing == "smooth":
        assert dyn.front_rooted.any()  # the front-rooted rows are exercised
    q_knee, qd_knee = measured_knees(g, 11)
    n = g.q.shape[0]
    got = {"tau": [], "A": [], "c": [], "A_flat": [], "c_flat": []}
    ref = {key: [] for key in got}
    for k in range(n):
        got["tau"].append(dyn.knee_torque(k, q_knee[k], qd_knee[k]))
        ref["tau"].append(dyn._knee_torque_unfolded(k, q_knee[k], qd_knee[k]))
        for slope, (ka, kc) in ((True, ("A", "c")), (False, ("A_flat", "c_flat"))):
            A, c = dyn.knee_rows(k, q_knee[k], qd_knee[k], couple_slope=slope)
            A0, c0 = dyn._knee_rows_unfolded(k, q_knee[k], qd_knee[k], couple_slope=slope)
            got[ka].append(A), got[kc].append(c), ref[ka].append(A0), ref[kc].append(c0)
    scale = np.abs(np.array(ref["tau"])).max()
    assert scale > 50.0  # knee torques of walking, not a degenerate table
    if sharing == "smooth":
        # the couple's slope is in A with couple_slope=True only: the two settings differ
        assert np.abs(np.array(ref["A"]) - np.array(ref["A_flat"])).max() > 1e-3
    for key in got:
        assert_allclose(np.array(got[key]), np.array(ref[key]), rtol=0, atol=1e-9 * scale,
                        err_msg=key)


@pytest.mark.parametrize("name,sharing", CASES)
def test_folded_tick_equals_core_inverse_dynamics(name, sharing):
    g = samples(name, sharing)
    dyn = MeasuredKneeDynamics(BODY, g)
    assert not dyn.front_rooted.any()
    q_knee, qd_knee = measured_knees(g, 12)
    n = g.q.shape[0]
    tau_core = core_torques(g, q_knee, qd_knee)
    scale = np.abs(tau_core).max()
    tau = np.array([dyn.knee_torque(k, q_knee[k], qd_knee[k]) for k in range(n)])
    assert_allclose(tau, tau_core, rtol=0, atol=1e-9 * scale)
    rows = [dyn.knee_rows(k, q_knee[k], qd_knee[k]) for k in range(n)]
    A = np.array([r[0] for r in rows])
    c = np.array([r[1] for r in rows])
    qdd_ref = g.qdd[:, KNEE_INDEX]
    # the rows reproduce the torque at the row's accelerations (the couple included)
    assert_allclose(np.einsum("nij,nj->ni", A, qdd_ref) + c, tau_core, rtol=0,
                    atol=1e-9 * scale)
    # affine in the knee accelerations everywhere but in smooth double support (the couple's
    # centre of pressure clips at the patches' ends): A from unit changes, c the rest
    affine = ~np.asarray(g.double_support, dtype=bool) | (sharing == "equal")
    assert affine.sum() > n // 2
    cols = [core_torques(g, q_knee, qd_knee, qdd_ref + np.eye(2)[i]) - tau_core
            for i in range(2)]
    A_core = np.stack(cols, axis=-1)
    c_core = tau_core - np.einsum("nij,nj->ni", A_core, qdd_ref)
    assert_allclose(A[affine], A_core[affine], rtol=0, atol=1e-9 * scale)
    assert_allclose(c[affine], c_core[affine], rtol=0, atol=1e-9 * scale)
