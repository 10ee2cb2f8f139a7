"""`orthosis analyze` end to end, in-process: files, columns, and numbers equal to the core's."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from orthosis_ros.commands import cli
from orthosis_ros.ros import paths
from orthosis_ros.ros.paths import CROUCH_GAIT_FILE, DEFAULT_GAIT_FILE
from orthosis_ros.core.analysis_report import trajectory_columns
from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.analysis import analyze_gait
from orthosis_ros.core.body import load_body
from orthosis_ros.core.device import body_with_device, device_parts, load_device
from orthosis_ros.core.gait import LEG_JOINTS, evaluate_gait, load_gait
from orthosis_ros.core.kinematics import JOINTS
from orthosis_ros.commands.figures import FIGURES

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
#: what ``orthosis analyze`` runs without --gait (the upright gait, issue 10 item 6), and the
#: paper-contact crouch gait, named where a test needs the paper's contact (CSV gaits are)
DEFAULT_GAIT = CONFIG / DEFAULT_GAIT_FILE
CROUCH_GAIT = CONFIG / CROUCH_GAIT_FILE

SEGMENTS_DOC = ["right_toe", "right_foot", "right_shank", "right_thigh", "hat", "left_thigh",
                "left_shank", "left_foot", "left_toe"]
TAU_DOC = ["right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
           "right_mtp", "left_mtp"]
# The columns as the README documents them, spelled out here independently of the code.
COLUMNS_DOC = (
    ["t", "stance", "contact"]
    + [f"{q}_{s}" for s in SEGMENTS_DOC
       for q in ("theta", "dtheta", "ddtheta", "com_x", "com_y")]
    + [f"tau_{j}" for j in TAU_DOC]
    + [c for side in ("right", "left") for c in (
        f"power_{side}_knee", f"copper_loss_{side}_knee", f"electrical_{side}_knee",
        f"pinion_angle_{side}", f"pinion_speed_{side}", f"pinion_torque_{side}",
        f"transmission_angle_{side}", f"electrical_{side}_pinion")]
    + ["zmp_x", "dbm", "support_min_x", "support_max_x"]
)


def read_trajectory(path):
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    cols = {name: [r[i] for r in rows] for i, name in enumerate(header)}
    return header, rows, cols


def floats(cols, name):
    return np.array([float(v) for v in cols[name]])


def _dressed_analysis(gait_path):
    """The core on ``gait_path``: the paper's body with the orthosis's parts folded in (what
    ``orthosis analyze`` uses unless ``--no-device``)."""
    body = load_body(CONFIG / "body.yaml")
    gait = load_gait(gait_path)
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    body = body_with_device(body, device_parts(load_device(CONFIG / "device.yaml"), body, mech))
    return analyze_gait(body, gait, mech)


@pytest.fixture(scope="module")
def default_analysis():
    """The core on the defaults (the default gait, the device included)."""
    return _dressed_analysis(DEFAULT_GAIT)


@pytest.fixture(scope="module")
def crouch_analysis():
    """The core on the crouch gait (paper contact): what a CSV of its angles must reproduce."""
    return _dressed_analysis(CROUCH_GAIT)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """One run on the defaults, figures included (the only test run that draws them)."""
    out = tmp_path_factory.mktemp("analyze")
    assert cli.main(["analyze", "--out", str(out)]) == 0
    return out


def test_default_run_writes_every_file(default_run):
    expected = {"trajectory.csv", "model.yaml", "summary.json", *FIGURES}
    assert expected <= {p.name for p in default_run.iterdir()}
    for name in FIGURES:
        assert (default_run / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_trajectory_has_201_rows_and_the_documented_columns(default_run):
    header, rows, cols = read_trajectory(default_run / "trajectory.csv")
    assert header == COLUMNS_DOC
    assert trajectory_columns() == COLUMNS_DOC
    assert len(rows) == 201  # paper §V-C: m = 201 samples, 0..8 s step 0.04 s
    assert_allclose(floats(cols, "t"), np.arange(201) * 0.04, rtol=0, atol=1e-12)
    assert set(cols["stance"]) == {"right", "left"}
    # the default gait rolls over the foot (core.rollover): heel strike to toe-off
    assert set(cols["contact"]) <= {"heel_only", "flat_foot", "toe_only", "tip_only", "double"}


def test_trajectory_values_equal_the_core(default_run, default_analysis):
    a = default_analysis
    _, _, cols = read_trajectory(default_run / "trajectory.csv")
    for j in TAU_DOC:
        assert_allclose(floats(cols, f"tau_{j}"), a.torque_nm[:, JOINTS.index(j)],
                        rtol=0, atol=1e-12, err_msg=j)
    assert_allclose(floats(cols, "zmp_x"), a.zmp_x_m, rtol=0, atol=1e-12)
    assert_allclose(floats(cols, "dbm"), a.dbm_m, rtol=0, atol=1e-12)
    for side in ("right", "left"):
        k = a.knees[side]
        assert_allclose(floats(cols, f"pinion_torque_{side}"), k.mechanism.pinion_torque_nm,
                        rtol=0, atol=1e-12)
        assert_allclose(floats(cols, f"electrical_{side}_pinion"), k.geared.electrical_w,
                        rtol=0, atol=1e-12)
    assert cols["stance"] == ["right" if r else "left" for r in a.samples.stance_right]
    assert cols["contact"] == list(a.samples.contact)


def test_summary_equals_the_core(default_run, default_analysis):
    a = default_analysis
    s = json.loads((default_run / "summary.json").read_text())
    for side in ("right", "left"):
        k, ks = a.knees[side], s["knees"][side]
        assert ks["max_abs_torque_without_nm"] == pytest.approx(k.saving.max_abs_without_nm,
                                                                rel=1e-12)
        assert ks["max_abs_torque_with_nmm"] == pytest.approx(1e3 * k.saving.max_abs_with_nm,
                                                              rel=1e-12)
        assert ks["max_torque_ratio"] == pytest.approx(k.saving.max_ratio, rel=1e-12)
        assert ks["aap_saving_percent"] == pytest.approx(k.saving.aap_percent, rel=1e-12)
        rpm = np.max(np.abs(k.mechanism.pinion_speed_rad_s)) * 60 / (2 * np.pi)
        assert ks["peak_pinion_speed_rpm"] == pytest.approx(rpm, rel=1e-12)
        assert ks["mechanism_valid"] is True
        e = ks["energy_per_cycle_j"]
        assert e["direct"] == pytest.approx(k.direct.energy_j[-1], rel=1e-12)
        assert e["geared_no_regen"] == pytest.approx(k.geared.energy_no_regen_j[-1], rel=1e-12)
        # Virtual work: the mechanism changes torque and speed, not the mechanical work, so
        # both drives' energy minus their own copper loss is the same knee work.
        assert e["direct"] - e["direct_copper_loss"] == pytest.approx(e["mechanical"], abs=1e-9)
        assert e["geared"] - e["geared_copper_loss"] == pytest.approx(e["mechanical"], abs=1e-6)
        # Paper §V-C reports 92 % for its gait; ours is designed here (its Figs 4-5 give no
        # numbers), so only the order of the saving is comparable.
        assert 85.0 < ks["aap_saving_percent"] < 98.0
    st = s["stability"]
    assert st["min_dbm_mm"] == pytest.approx(1e3 * a.dbm_m.min(), rel=1e-12)
    assert st["min_dbm_time_s"] == pytest.approx(a.t[np.argmin(a.dbm_m)], abs=1e-12)
    assert st["stable"] is bool(np.all(a.dbm_m >= 0.020))
    assert st["unstable_samples"] == int(np.count_nonzero(a.dbm_m < 0.020))
    assert s["paper"]["max_abs_knee_torque_without_nmm"] == 118504.81
    assert s["paper"]["max_abs_knee_torque_with_nmm"] == 10530.15


def test_model_yaml_holds_si_parameters(default_run):
    model = yaml.safe_load((default_run / "model.yaml").read_text())
    assert model["body"]["thigh"]["length_m"] == pytest.approx(0.48)
    knots = yaml.safe_load(DEFAULT_GAIT.read_text())["knots"]["time_s"]
    assert model["gait"]["knot_count"] == len(knots)
    assert model["gait"]["sample_dt_s"] == pytest.approx(0.04)
    assert model["mechanism"]["crank_p_m"] == pytest.approx(25.41e-3)
    assert np.degrees(model["mechanism"]["rocker_range_rad"]) == pytest.approx([46.0, 90.0],
                                                                                abs=0.05)
    assert model["analysis"] == {"stability_margin_m": 0.02, "copper_loss_k_w_per_nm2": 0.025}


def test_negative_mass_exits_2_naming_the_field(tmp_path, capsys):
    data = yaml.safe_load((CONFIG / "body.yaml").read_text())
    data["segments"]["thigh"]["mass_kg"] = -21.4
    bad = tmp_path / "body_bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert cli.main(["analyze", "--body", str(bad), "--out", str(tmp_path / "o"),
                     "--no-figures"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("orthosis: error: ")
    assert "thigh.mass_kg" in err[-1] and str(bad) in err[-1]
    assert "Traceback" not in "\n".join(err)
    assert not (tmp_path / "o").exists()


def test_missing_mechanism_file_exits_2(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert cli.analyze_main(["--mechanism", str(missing), "--out", str(tmp_path),
                             "--no-figures"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"orthosis: error: mechanism config not found: {missing}")


def test_cycle_time_6_gives_151_rows_at_the_gait_step(tmp_path):
    assert cli.main(["analyze", "--cycle-time", "6", "--out", str(tmp_path),
                     "--no-figures"]) == 0
    _, rows, cols = read_trajectory(tmp_path / "trajectory.csv")
    assert len(rows) == 151
    assert_allclose(np.diff(floats(cols, "t")), 0.04, rtol=0, atol=1e-12)
    model = yaml.safe_load((tmp_path / "model.yaml").read_text())
    assert model["gait"]["cycle_time_s"] == 6.0


def test_dt_that_does_not_divide_the_cycle_is_refused(tmp_path, capsys):
    assert cli.main(["analyze", "--dt", "0.03", "--out", str(tmp_path), "--no-figures"]) == 2
    assert "--dt 0.03" in capsys.readouterr().err


def write_gait_csv(path, t, q_rad):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s"] + [f"right_{j}_deg" for j in LEG_JOINTS])
        for i in range(t.size):
            w.writerow([repr(float(t[i]))] + [
                repr(float(np.degrees(q_rad[i, JOINTS.index(f"right_{j}")])))
                for j in LEG_JOINTS])


def test_csv_of_the_knot_table_reproduces_the_default_exactly(tmp_path, crouch_analysis):
    # Same knots -> the same periodic Akima spline: only rounding separates the two. A CSV gait
    # has the paper's contact: the crouch gait's table (the default until issue 10 item 6).
    gait = load_gait(CROUCH_GAIT)
    knots = np.asarray(gait.knot_time_s)
    q = np.zeros((knots.size, len(JOINTS)))
    for j in LEG_JOINTS:
        q[:, JOINTS.index(f"right_{j}")] = gait.right[j]
    write_gait_csv(tmp_path / "knots.csv", knots, q)
    assert cli.main(["analyze", "--gait", str(tmp_path / "knots.csv"),
                     "--double-support-fraction", "0.75", "--load-sharing", "equal",
                     "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    _, _, cols = read_trajectory(tmp_path / "o" / "trajectory.csv")
    a = crouch_analysis
    for j in TAU_DOC:
        assert_allclose(floats(cols, f"tau_{j}"), a.torque_nm[:, JOINTS.index(j)],
                        rtol=0, atol=1e-9, err_msg=j)


def test_csv_of_dense_samples_reproduces_the_default_torques(tmp_path, crouch_analysis):
    """Akima through the crouch gait's 0.04 s samples instead of its 0.1 s knots.

    The angles agree at the samples (interpolation), but Akima is only C1: the default's
    second derivative jumps at each 0.1 s knot, and the new spline puts knots elsewhere and
    estimates slopes from neighbouring samples only, so the accelerations differ locally by up
    to ~5.5 rad/s^2 (measured; peak |qdd| is 7.1 rad/s^2). Torque is linear in qdd, so single
    samples differ by up to ~43 N m (in double support). The checks are therefore on what the
    analysis reports: peak knee torque within 2 % (measured 0.8 %), the knee torque's RMS
    difference within 5 % of its peak (measured 3.5 %), and the A.A.P. saving, which is
    ``1 - mean |d theta_knee / d theta_pinion|`` and so depends on the knee angles only, to
    1e-9 (those agree to rounding at the samples).
    """
    a = crouch_analysis  # a CSV gait has the paper's contact: the crouch gait's samples
    # the gait's own angles (before the analysis closes the double-support loop)
    write_gait_csv(tmp_path / "dense.csv", a.t[:-1],
                   evaluate_gait(load_gait(CROUCH_GAIT), a.t[:-1]).q)
    assert cli.main(["analyze", "--gait", str(tmp_path / "dense.csv"),
                     "--double-support-fraction", "0.75", "--load-sharing", "equal",
                     "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    _, rows, cols = read_trajectory(tmp_path / "o" / "trajectory.csv")
    assert len(rows) == 201
    assert cols["contact"] == list(a.samples.contact)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    for side in ("right", "left"):
        ref = a.knees[side].knee_torque_nm
        tau = floats(cols, f"tau_{side}_knee")
        peak = np.abs(ref).max()
        assert np.abs(tau).max() == pytest.approx(peak, rel=0.02)
        assert np.sqrt(np.mean((tau - ref) ** 2)) < 0.05 * peak
        assert summary["knees"][side]["aap_saving_percent"] == pytest.approx(
            a.knees[side].saving.aap_percent, abs=1e-9)


def test_config_path_falls_back_to_the_ament_share_dir(tmp_path, monkeypatch):
    prefix = tmp_path / "install"
    (prefix / "share/ament_index/resource_index/packages").mkdir(parents=True)
    (prefix / "share/ament_index/resource_index/packages/orthosis_ros").write_text("")
    (prefix / "share/orthosis_ros/config").mkdir(parents=True)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert paths.config_path("body.yaml") == REPO / "config" / "body.yaml"  # checkout first
    monkeypatch.setattr(paths, "_REPO_ROOT", tmp_path / "not_a_checkout")
    assert paths.config_path("body.yaml") == prefix / "share/orthosis_ros/config/body.yaml"
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "empty"))
    with pytest.raises(FileNotFoundError, match="orthosis_ros"):
        paths.config_path("body.yaml")


def test_analyze_does_not_import_rclpy_or_matplotlib_without_figures(tmp_path):
    code = (
        "import sys\n"
        "from orthosis_ros.commands import cli\n"
        f"assert cli.main(['analyze', '--no-figures', '--out', {str(tmp_path)!r}]) == 0\n"
        "print(sorted(m for m in ('rclpy', 'matplotlib') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_unknown_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_output_path_that_is_a_file_exits_2(tmp_path, capsys):
    blocker = tmp_path / "out"
    blocker.write_text("")
    assert cli.main(["analyze", "--out", str(blocker), "--no-figures"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"orthosis: error: File exists: {blocker}")


# --- the mechanism's limits, the device option ---------------------------------------------------


def write_mechanism(path, **changes):
    data = yaml.safe_load((CONFIG / "mechanism_paper.yaml").read_text())
    data.update(changes)
    path.write_text(yaml.safe_dump(data))
    return path


def knee_angle(t, gait_path=DEFAULT_GAIT):
    """The analysis's right knee angle at times t (rad), from the core."""
    body = load_body(CONFIG / "body.yaml")
    a = analyze_gait(body, load_gait(gait_path), None, np.atleast_1d(t))
    return a.samples.q[:, JOINTS.index("right_knee")]


def test_gait_past_a_dead_point_writes_everything_and_reports_the_spans(tmp_path, capsys):
    """Mounting angle 50 deg: the rocker passes the 90 deg dead point whenever the knee flexes
    past 40 deg. Exit status 3, every file and figure written, the spans in summary.json with
    times where the knee crosses the limit (checked by root-finding on the core's knee angle),
    the knee range and the limit's name; the pinion columns are NaN inside, finite outside.
    On the crouch gait by name: its knee passes 40 deg in stance and in swing (two spans a
    side); the upright default's only in swing."""
    from scipy.optimize import brentq

    mech = write_mechanism(tmp_path / "m.yaml", mounting_angle_deg=50.0)
    out = tmp_path / "o"
    assert cli.main(["analyze", "--mechanism", str(mech), "--gait", str(CROUCH_GAIT),
                     "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "dead_point" in err and "exit status 3" in err
    expected = {"trajectory.csv", "model.yaml", "summary.json"} | set(FIGURES)
    assert expected <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["mechanism_valid"] is False
    lim = summary["mechanism_limits"]
    assert lim["follows_the_gait"] is False
    dead = [s for s in lim["spans"] if s["limit"] == "dead_point" and s["side"] == "right"]
    assert len(dead) >= 2
    _, hi = fb.rocker_range(fb.load_mechanism(mech))
    knee_limit = hi - np.radians(50.0)  # alpha = mounting + knee
    for s in dead:
        assert s["knee_range_deg"][1] > np.degrees(knee_limit)
        assert s["knee_range_deg"][0] == pytest.approx(np.degrees(knee_limit), abs=0.05)
        assert "past the dead point at 90.0" in s["detail"]
        for edge in ("start_s", "end_s"):
            t0 = s[edge]
            if 0.0 < t0 < 8.0:  # not cut by the cycle's ends
                root = brentq(lambda t: knee_angle(t, CROUCH_GAIT)[0] - knee_limit, t0 - 0.01,
                              t0 + 0.01)
                assert t0 == pytest.approx(root, abs=2e-4), edge
    _, _, cols = read_trajectory(out / "trajectory.csv")
    t = floats(cols, "t")
    pin = floats(cols, "pinion_torque_right")
    knee = knee_angle(t, CROUCH_GAIT)
    inside = knee > knee_limit + 1e-6
    outside = knee < knee_limit - 1e-6
    assert inside.any() and outside.any()
    assert np.isnan(pin[inside]).all() and np.isfinite(pin[outside]).all()


def test_a_design_that_never_assembles_still_writes_everything(tmp_path, capsys):
    mech = write_mechanism(tmp_path / "m.yaml", fixed_link_s_mm=400.0)
    out = tmp_path / "o"
    assert cli.main(["analyze", "--mechanism", str(mech), "--out", str(out), "--no-figures"]) == 3
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "pinion |tau| max with mechanism:  n/a N m" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    kinds = {s["limit"] for s in summary["mechanism_limits"]["spans"]}
    assert kinds == {"assembly"}
    assert summary["overall"]["max_abs_torque_with_nm"] is None
    assert (out / "trajectory.csv").exists() and (out / "model.yaml").exists()


def test_a_dead_point_between_samples_is_caught(tmp_path):
    """The knee's peak between two 0.04 s samples: the mounting angle puts the dead point above
    every sample but below the peak in between. The limit check (20x finer) still reports it."""
    fine = np.linspace(0.0, 8.0, 8001)
    coarse = np.arange(201) * 0.04
    q_fine, q_coarse = knee_angle(fine), knee_angle(coarse)
    assert q_fine.max() > q_coarse.max() + 1e-5
    paper = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    _, hi = fb.rocker_range(paper)
    mount = hi - 0.5 * (q_fine.max() + q_coarse.max())
    mech = write_mechanism(tmp_path / "m.yaml", mounting_angle_deg=float(np.degrees(mount)))
    out = tmp_path / "o"
    assert cli.main(["analyze", "--mechanism", str(mech), "--out", str(out), "--no-figures"]) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["mechanism_valid"] is True  # every sample assembles...
    assert any(s["limit"] == "dead_point" for s in summary["mechanism_limits"]["spans"])


def test_device_mass_is_included_by_default_and_both_peaks_are_reported(tmp_path, capsys):
    out = tmp_path / "with"
    assert cli.main(["analyze", "--out", str(out), "--no-figures"]) == 0
    bare_out = tmp_path / "bare"
    assert cli.main(["analyze", "--no-device", "--out", str(bare_out), "--no-figures"]) == 0
    head = capsys.readouterr().out
    assert "the orthosis's own mass" in head and "--no-device" in head
    body = load_body(CONFIG / "body.yaml")
    gait = load_gait(DEFAULT_GAIT)
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    bare = analyze_gait(body, gait, mech)
    _, _, cols = read_trajectory(bare_out / "trajectory.csv")
    assert_allclose(floats(cols, "tau_right_knee"), bare.torque_nm[:, JOINTS.index("right_knee")],
                    rtol=0, atol=1e-9)
    peak_bare = max(np.abs(bare.knees[s].knee_torque_nm).max() for s in ("right", "left"))
    for run in (out, bare_out):
        dev = json.loads((run / "summary.json").read_text())["device"]
        assert dev["peak_knee_torque_without_device_nm"] == pytest.approx(peak_bare, rel=1e-12)
        assert dev["peak_knee_torque_with_device_nm"] > peak_bare
        assert 3.0 < dev["mass_kg"] < 7.0
    assert json.loads((out / "summary.json").read_text())["device"]["included"] is True
    model = yaml.safe_load((out / "model.yaml").read_text())
    assert {p["name"] for p in model["device"]["parts_per_leg_and_hat"]} >= {"motor", "gearhead"}


def test_dt_error_names_the_nearest_steps_that_divide(tmp_path, capsys):
    assert cli.main(["analyze", "--dt", "0.03", "--out", str(tmp_path), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("orthosis: error: --dt 0.03 s does not divide the cycle time 8 s")
    assert "0.0299625 s or 0.0300752 s" in err  # 8 / 267 and 8 / 266
    assert not (tmp_path / "trajectory.csv").exists()


def test_a_gait_that_flexes_the_knee_past_the_four_bars_range(tmp_path, capsys):
    """The crouch gait with the knee's flexion scaled by 1.25 (peak 63 deg) as a CSV, on the
    paper's mechanism, whose rocker reaches its 90 deg dead point at 54.2 deg of knee flexion:
    exit status 3, every output written, dead-point spans whose knee ranges start at the limit
    (unless cut by the cycle's ends) and reach the gait's peak."""
    gait = load_gait(CROUCH_GAIT)  # evaluate_gait: the paper's contact
    t = np.arange(200) * 0.04
    q = evaluate_gait(gait, t).q.copy()
    q[:, JOINTS.index("right_knee")] *= 1.25
    write_gait_csv(tmp_path / "deep.csv", t, q)
    out = tmp_path / "o"
    assert cli.main(["analyze", "--gait", str(tmp_path / "deep.csv"), "--double-support-fraction",
                     "0.75", "--out", str(out)]) == 3
    assert "Traceback" not in capsys.readouterr().err
    expected = {"trajectory.csv", "model.yaml", "summary.json"} | set(FIGURES)
    assert expected <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    mech = fb.load_mechanism(CONFIG / "mechanism_paper.yaml")
    _, hi = fb.rocker_range(mech)
    limit_deg = np.degrees(hi - mech.mounting_angle_rad)
    spans = [s for s in summary["mechanism_limits"]["spans"] if s["limit"] == "dead_point"]
    assert {s["side"] for s in spans} == {"right", "left"}
    peak = np.degrees(np.abs(q[:, JOINTS.index("right_knee")]).max())
    for s in spans:
        if 0.0 < s["start_s"] and s["end_s"] < 8.0:  # not cut by the cycle's ends
            assert s["knee_range_deg"][0] == pytest.approx(limit_deg, abs=0.05)
        assert s["knee_range_deg"][0] >= limit_deg - 0.05
        assert limit_deg < s["knee_range_deg"][1] <= peak + 0.5
        assert s["start_s"] <= s["end_s"]
    assert max(s["knee_range_deg"][1] for s in spans) == pytest.approx(peak, abs=0.5)
    assert any(0.0 < s["start_s"] and s["end_s"] < 8.0 for s in spans)
