"""The upright gait (config/gait_upright.yaml): paper-like, not crouched (issue 10 item 6).

Held against the paper's givens (8 s cycle, 780 mm stride, the paper's four-bar), the project's
margins (config/controller.yaml's DBM margin, config/optimizer.yaml's dead-point margin) and
geometry the design does not compute itself: the rollover model's own footprints and a 1 ms
grid with every knot and event on both sides, i.e. between the 0.04 s samples.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from orthosis_ros.commands import cli
from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.analysis import KNEE_COLUMNS, analyze_gait
from orthosis_ros.core.body import load_body
from orthosis_ros.core.gait import evaluate_gait, load_gait
from orthosis_ros.core.gait_design_upright import GAIT_FILE, UprightGaitDesign, write_gait_yaml
from orthosis_ros.core.gait_extremes import SIDES, knee_extremes, knee_states, pinion_speed_peak
from orthosis_ros.core.gait_metrics import check_times, report, stance_masks
from orthosis_ros.core.device import load_device
from orthosis_ros.core.optimizer_config import load_optimizer_config
from orthosis_ros.core.rollover import evaluate_rollover

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
BODY = load_body(CONFIG / "body.yaml")
GAIT = load_gait(CONFIG / GAIT_FILE)
MECH = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
DEVICE = load_device(CONFIG / "device.yaml")
DBM_MARGIN_M = yaml.safe_load((CONFIG / "controller.yaml").read_text())[
    "safety_monitor"]["ros__parameters"]["dbm_margin_m"]
DEAD_POINT_MARGIN_DEG = yaml.safe_load((CONFIG / "optimizer.yaml").read_text())[
    "constraints"]["dead_point_margin_deg"]


@pytest.fixture(scope="module")
def measured():
    return report(BODY, GAIT, MECH, DEVICE)


def test_config_matches_its_generator(tmp_path):
    """config/gait_upright.yaml is exactly what UprightGaitDesign() writes."""
    out = tmp_path / "gait.yaml"
    write_gait_yaml(BODY, UprightGaitDesign(), out)
    assert out.read_text() == (CONFIG / GAIT_FILE).read_text()


def test_keeps_the_papers_cycle_and_stride_with_a_longer_stance():
    assert GAIT.cycle_time_s == 8.0 and GAIT.sample_dt_s == 0.04
    assert GAIT.contact_model == "rollover" and GAIT.load_sharing == "smooth"
    # the footprints the rollover model puts down from the kinematics, not the YAML's number
    _, info = evaluate_rollover(BODY, GAIT, np.array([0.0]))
    assert info.stride_length_m == pytest.approx(0.780, abs=2e-3)
    assert info.landing_point == {"left": "heel", "right": "heel"}  # heel strike
    assert all(abs(h) < 5e-3 for h in info.landing_height_m.values())
    # 66.5 %: at 0.1 m/s (8 s, 780 mm) the centre of mass crosses most of each 390 mm step in
    # double support, so it stays over the one 260 mm foot in single support with the DBM
    # margin (the first design's 62.4 % left 23 mm); slow walking has the longer stance too
    assert 0.55 <= GAIT.stance_fraction <= 0.70


def test_stance_knee_is_not_crouched_between_the_samples(measured):
    rep, a = measured
    # loading response and single support: heel strike to the other heel strike
    assert rep.loading_knee_peak_deg + rep.knee_bound_deg <= 20.0
    # the crouch gait, by the same measure, for reference
    crouch, _ = report(BODY, load_gait(CONFIG / "gait_reduced.yaml"), MECH, DEVICE)
    assert crouch.loading_knee_peak_deg > 45.0
    # the grid is fine: a 0.5 ms grid finds the same peak to the Taylor bound
    t = check_times(GAIT, 5e-4)
    g = analyze_gait(BODY, GAIT, None, t).samples
    _, loading = stance_masks(GAIT, g.cycle_fraction)
    fine = np.rad2deg(g.q[loading, KNEE_COLUMNS["right"]]).max()
    assert fine <= rep.loading_knee_peak_deg + rep.knee_bound_deg + 1e-9


def test_dbm_holds_the_controllers_margin_between_the_samples(measured):
    rep, a = measured
    assert rep.min_dbm_mm >= 1e3 * DBM_MARGIN_M  # with the orthosis's mass, as analyze runs
    assert rep.min_dbm_bare_mm >= 1e3 * DBM_MARGIN_M  # and the paper's model without it
    assert a.t.size > 8000  # 1 ms grid plus knots and events


def test_the_papers_four_bar_assembles_over_it(measured):
    rep, _ = measured
    ext = knee_extremes(BODY, GAIT, 1e-3)
    lo, hi = ext.angle_range_rad
    margin = np.degrees(float(fb.dead_point_margin(MECH, lo, hi)))
    assert margin >= DEAD_POINT_MARGIN_DEG
    assert margin == pytest.approx(rep.dead_point_margin_deg, abs=1e-9)
    # assembles at every point of the continuous range (closed-form rocker interval)
    a_min, a_max = fb.rocker_range(MECH)
    alpha = MECH.mounting_angle_rad + MECH.direction * np.array([lo, hi])
    assert a_min < alpha.min() and alpha.max() < a_max


def test_peak_knee_torque_is_near_the_papers(measured):
    rep, _ = measured
    crouch, _ = report(BODY, load_gait(CONFIG / "gait_reduced.yaml"), MECH, DEVICE)
    assert rep.peak_knee_nm < 0.75 * crouch.peak_knee_nm
    assert rep.peak_knee_bare_nm == pytest.approx(118.5, rel=0.25)


def test_pinion_speed_stays_under_the_motor_limit_between_the_samples(measured):
    """The pinion's peak speed over the continuous cycle (gait_extremes.pinion_speed_peak,
    refined between the 1 ms grid points) under the motor and gearhead's limit less the
    optimiser's margin (config/optimizer.yaml: 151.5 rpm, held at 143.9); against a brute
    0.05 ms grid over 40 ms around the peak through the four-bar's closed form directly."""
    rep, _ = measured
    cfg = load_optimizer_config(CONFIG / "optimizer.yaml")
    held_rpm = cfg.held_pinion_speed_rad_s * 60 / (2 * np.pi)
    assert held_rpm == pytest.approx(143.94, abs=0.01)
    assert rep.pinion_peak_rpm + rep.pinion_bound_rpm <= held_rpm
    peak = pinion_speed_peak(BODY, GAIT, MECH, 1e-3)
    t = np.mod(peak.t_s + np.arange(-400, 401) * 5e-5, GAIT.cycle_time_s)
    q, qd, qdd = knee_states(BODY, GAIT, t)
    k = SIDES.index(peak.side)
    brute = np.abs(fb.analyze(MECH, q[k], qd[k], qdd[k], np.zeros_like(q[k]))
                   .pinion_speed_rad_s).max()
    assert brute <= peak.peak_rad_s + peak.bound_rad_s + 1e-9
    assert peak.peak_rad_s >= brute - 1e-3  # the refinement found the peak
    # the old design's terminal swing, for reference, was over the limit itself (162.7 rpm)
    assert rep.pinion_peak_rpm < 0.9 * cfg.motor.pinion_speed_limit_rad_s * 60 / (2 * np.pi)


def test_stance_knee_over_the_whole_stance_is_its_pre_swing_flexion(measured):
    """Heel strike to toe-off the knee exceeds 20 deg only in pre-swing (after the other heel
    strike, as the load moves to the front foot), at up to 35.0 deg, with the knee torque there
    at most a third of the peak: the 20 deg target holds over loading response and single
    support (the crouch measure), not over the whole stance (see docs/paper-deviations.md)."""
    rep, a = measured
    s = a.samples
    knee = np.rad2deg(s.q[:, KNEE_COLUMNS["right"]])
    stance, loading = stance_masks(GAIT, s.cycle_fraction)
    over = stance & (knee > 20.0)
    assert not (over & loading).any()
    assert float(s.cycle_fraction[over].min()) >= float(GAIT.events["left_heel_strike"])
    assert rep.stance_knee_peak_deg == pytest.approx(knee[stance].max(), abs=1e-12)
    tau = np.abs(a.knees["right"].knee_torque_nm)
    assert tau[over].max() <= rep.peak_knee_nm / 3


def test_controller_stack_refuses_it_with_a_clear_error():
    """The body-free evaluation (gait.evaluate_gait) handles the paper's contact only; the
    controller, plant and monitor place a rollover gait's feet with the body
    (core.analysis.gait_samples; test_control_rollover)."""
    with pytest.raises(ValueError, match="paper's contact model"):
        evaluate_gait(GAIT, np.array([0.0]))


def test_analyze_prints_the_peak_beside_the_papers(tmp_path, capsys):
    code = cli.main(["analyze", "--gait", str(CONFIG / GAIT_FILE), "--no-figures",
                     "--out", str(tmp_path)])
    assert code == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "the paper: 118.5 N m" in head and GAIT_FILE in head
    summary = yaml.safe_load((tmp_path / "summary.json").read_text())
    assert summary["gait"]["loading_single_support_knee_peak_flexion_deg"] <= 20.0


def test_it_is_the_default_and_the_crouch_gait_is_one_by_name(tmp_path, capsys):
    """Without a gait, analyze loads config/gait_upright.yaml. The nodes, bringup and optimize
    (a design is published to the running controller: sized on its gait) run it too
    (RUN_GAIT_FILE, since session 10: until the driver's torque residual judged the wearer at
    the estimate's phase uncertainty they ran the crouch gait, and this asserted
    RUN_GAIT_FILE == CROUCH_GAIT_FILE). A bag without its configs is recomputed on the crouch
    gait, which every run recorded before the configs were ran. ``--gait`` gives one gait to
    every node of a bringup, the loop's too."""
    import argparse

    from orthosis_ros.commands import bringup, bringup_config, optimize
    from orthosis_ros.recording.run_config import load_run_config
    from orthosis_ros.ros.paths import CROUCH_GAIT_FILE, DEFAULT_GAIT_FILE, RUN_GAIT_FILE
    assert (DEFAULT_GAIT_FILE, CROUCH_GAIT_FILE) == ("gait_upright.yaml", "gait_reduced.yaml")
    assert RUN_GAIT_FILE == DEFAULT_GAIT_FILE
    assert cli.main(["analyze", "--no-figures", "--out", str(tmp_path / "a")]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert "gait_upright.yaml" in head and "the paper: 118.5 N m" in head
    summary = yaml.safe_load((tmp_path / "a" / "summary.json").read_text())
    assert Path(summary["gait"]["file"]).name == "gait_upright.yaml"
    assert Path(optimize._config_paths()["gait"]).name == RUN_GAIT_FILE
    params = bringup_config.default_params_file()
    ns = bringup.build_parser().parse_args([])
    assert Path(bringup_config.config_files(params, bringup_config.overrides(ns))["gait"]
                ).name == RUN_GAIT_FILE
    assert load_run_config(None).texts["gait"] == (CONFIG / CROUCH_GAIT_FILE).read_text()
    from orthosis_ros.recording.run_config import CONFIG_FILES  # what a run records
    assert CONFIG_FILES["gait"] == RUN_GAIT_FILE
    upright = str(CONFIG / DEFAULT_GAIT_FILE)
    for mode in ("single", "loop"):
        ns = bringup.build_parser().parse_args(["--gait", upright, "--mode", mode,
                                                "--paper-clock"])
        ov = bringup_config.overrides(ns)
        assert {v["gait_file"] for v in ov.values()} == {str(Path(upright).resolve())}
        assert len(ov) == 4
        assert Path(bringup_config.config_files(params, ov)["gait"]).name == DEFAULT_GAIT_FILE
    loop = bringup_config.loop_params_file(params, ov, str(tmp_path / "loop.yaml"))
    assert yaml.safe_load(Path(loop).read_text())["control_loop"]["ros__parameters"][
        "gait_file"] == str(Path(upright).resolve())
    with pytest.raises(ValueError, match="--gait .*no such file"):
        bringup_config.overrides(argparse.Namespace(**dict(
            vars(bringup.build_parser().parse_args([])), gait=str(tmp_path / "none.yaml"))))
    # the crouch gait by name in analyze: the paper's flat-foot contact, its crouched knee
    assert cli.main(["analyze", "--no-figures", "--gait", str(CONFIG / CROUCH_GAIT_FILE),
                     "--out", str(tmp_path / "c")]) == 0
    summary = yaml.safe_load((tmp_path / "c" / "summary.json").read_text())
    assert summary["gait"]["contact_model"] == "paper"
    assert summary["gait"]["stance_knee_peak_flexion_deg"] > 45.0
