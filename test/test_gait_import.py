"""Import of normalised lab tables and the consistency check of gaits (issue 10, item 3).

The table is the mean stride of the Apache-2.0 treadmill trial in test/data
(walking_trial_2d_gait_table.csv, written from walking_trial_2d.csv by
test/data/make_trial_gait_table.py; see test/data/README.md).

References: the table itself (angles at its samples after the documented low-pass, its declared
events), the trial it comes from (``trial_gait_table``), the geometry of the body (footprints
against the body's own travel), and hand-made faults with known size and place (a knee range
the four-bar cannot follow, a non-periodic table, a swing foot driven into the floor).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.body import load_body
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.gait_import import (
    _read_csv,
    check_gait,
    gait_from_table,
    is_normalised_table,
    load_table,
)
from orthosis_ros.core.kinematics import JOINTS
from orthosis_ros.core.rollover import evaluate_rollover

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "test" / "data" / "walking_trial_2d_gait_table.csv"
TRIAL = ROOT / "test" / "data" / "walking_trial_2d.csv"
EXAMPLE = ROOT / "docs" / "gait_table_example.yaml"
BODY = load_body(ROOT / "config" / "body.yaml")


def table_data():
    return _read_csv(TABLE)


def test_csv_and_yaml_tables_give_the_same_gait(tmp_path):
    data = table_data()
    y = tmp_path / "table.yaml"
    y.write_text(yaml.safe_dump(data))
    a, _ = load_table(TABLE)
    b, _ = load_table(y)
    t = np.linspace(0, a.cycle_time_s, 77, endpoint=False)
    ra, rb = evaluate_rollover(BODY, a, t)[0], evaluate_rollover(BODY, b, t)[0]
    assert_allclose(ra.q, rb.q, rtol=0, atol=1e-12)
    assert is_normalised_table(TABLE) and is_normalised_table(y)
    assert not is_normalised_table(ROOT / "config" / "gait_reduced.yaml")


def test_the_tables_are_the_trials_mean_stride():
    """The CSV (every 2 %) and the example (every 4 %) are what ``trial_gait_table`` computes
    from the trial's markers, to their 3 written decimals."""
    from orthosis_ros.core.moment_validation import load_lab_trial, trial_gait_table

    ref, info = trial_gait_table(load_lab_trial(TRIAL))
    rs = ref["samples"]
    example = yaml.safe_load(EXAMPLE.read_text())
    for got, step in ((table_data(), 1), (example, 2)):
        s = got["samples"]
        assert_allclose(s["percent"], rs["percent"][::step], rtol=0, atol=1e-9)
        for col in ("pelvis_tilt_deg", "hip_flexion_deg", "knee_flexion_deg",
                    "ankle_dorsiflexion_deg"):
            assert_allclose(s[col], rs[col][::step], rtol=0, atol=5e-4 + 1e-9, err_msg=col)
        assert got["cycle_time_s"] == pytest.approx(info["cycle_time_s"], abs=5e-4)
        assert got["stride_length_mm"] == pytest.approx(1e3 * info["stride_length_m"], abs=0.05)
        assert got["stance_percent"] == pytest.approx(info["stance_percent"], abs=0.005)
        assert got["pelvis_tilt_offset_deg"] == 0.0


def test_the_example_table_loads_through_load_gait():
    spec = load_gait(EXAMPLE)
    stance = yaml.safe_load(EXAMPLE.read_text())["stance_percent"]  # 64.85: the trial's
    assert spec.contact_model == "rollover"
    assert spec.events["right_toe_off"] == pytest.approx(stance / 100)
    assert check_gait(BODY, spec) is not None


def test_angles_follow_the_table_within_the_low_pass():
    """Hip, knee and ankle at the table's samples: the 6-harmonic fit stays within 1.5 deg of
    the 2 %-sampled means (their residual is what the low-pass removes); the hip is the lab's
    minus the pelvis-tilt offset (the table's: 0, its tilt is the trunk's lean), the ankle the
    lab's minus the mid-stance foot pitch."""
    data = table_data()
    spec, issues = gait_from_table(data, where="t")
    s = data["samples"]
    pct = np.asarray(s["percent"])[:-1]
    t = pct / 100 * spec.cycle_time_s
    q = evaluate_rollover(BODY, spec, t)[0].q
    tilt = np.asarray(s["pelvis_tilt_deg"])[:-1]
    offset = data.get("pelvis_tilt_offset_deg", tilt.mean())
    hip = np.rad2deg(q[:, JOINTS.index("right_hip")]) + offset
    knee = np.rad2deg(q[:, JOINTS.index("right_knee")])
    assert np.abs(hip - np.asarray(s["hip_flexion_deg"])[:-1]).max() < 1.5
    assert np.abs(knee - np.asarray(s["knee_flexion_deg"])[:-1]).max() < 1.5
    shift = [i for i in issues if "ankle angle is shifted" in i.message]
    assert len(shift) == 1  # named, with its size
    # the left leg is the right one half a cycle later
    tl = (t + spec.cycle_time_s / 2)
    ql = evaluate_rollover(BODY, spec, tl)[0].q
    assert_allclose(ql[:, JOINTS.index("left_knee")], q[:, JOINTS.index("right_knee")],
                    atol=1e-9)


def test_any_sample_count():
    """The table at every other sample (26 rows instead of 51) gives the same gait to 1 deg."""
    data = table_data()
    half = {k: v[::2] for k, v in data["samples"].items()}
    coarse, _ = gait_from_table({**data, "samples": half}, where="coarse")
    fine, _ = gait_from_table(data, where="fine")
    t = np.linspace(0, fine.cycle_time_s, 100, endpoint=False)
    qa = evaluate_rollover(BODY, coarse, t)[0].q
    qb = evaluate_rollover(BODY, fine, t)[0].q
    assert np.rad2deg(np.abs(qa - qb)).max() < 1.0


def test_stance_and_double_support_come_from_the_events():
    data = table_data()
    data.pop("events_percent", None)
    data["stance_percent"] = 60.0
    spec, _ = gait_from_table(data, where="t")
    assert spec.events == pytest.approx({"left_toe_off": 0.10, "left_heel_strike": 0.5,
                                         "right_toe_off": 0.60})
    t = np.linspace(0, spec.cycle_time_s, 1000, endpoint=False)
    g = evaluate_rollover(BODY, spec, t)[0]
    assert g.double_support.mean() == pytest.approx(0.2, abs=0.002)
    right_down = g.stance_right | (g.double_support & ~g.stance_right)
    assert right_down.mean() == pytest.approx(0.6, abs=0.002)


def test_footprints_come_from_the_gait():
    """The stride is where the swing foot lands, from the kinematics, not the table's number:
    over one cycle the body (hip and heels) travels one stride, 1e-9, and two steps make it.
    The trial's 1124 mm (belt speed times cycle time) is not what its angles put down on the
    paper's body (981 mm: another body, and the table's legs disagree); the check says so
    with both numbers. The two steps are equal (1e-3) once the trunk lean is made symmetric
    over the half cycle, as the mirrored leg is: the trial's lean has a once-per-stride part
    the mirror does not share, which makes its steps differ by 1.6 mm."""
    from orthosis_ros.core.kinematics import forward_kinematics

    data = table_data()
    spec, _ = gait_from_table(data, where="t")
    T = spec.cycle_time_s
    g, info = evaluate_rollover(BODY, spec, np.array([0.0, T]))
    kin = forward_kinematics(BODY, g.q, g.qd, g.qdd, g.stance_right, g.root, base=g.base)
    for point in ("hip", "right_heel", "left_heel"):
        assert np.diff(kin.points[point][:, 0])[0] == pytest.approx(info.stride_length_m,
                                                                    rel=1e-9), point
    assert (info.step_length_right_to_left_m + info.step_length_left_to_right_m
            == pytest.approx(info.stride_length_m, rel=1e-9))
    msgs = [str(i) for i in check_gait(BODY, spec)]
    declared = data["stride_length_mm"]
    assert abs(1e3 * info.stride_length_m - declared) > 0.01 * declared
    said = f"{1e3 * info.stride_length_m:.0f} mm apart per stride, the table says {declared:.0f}"
    assert any(said in m for m in msgs), msgs
    tilt = np.asarray(data["samples"]["pelvis_tilt_deg"][:-1])
    sym = 0.5 * (tilt + np.roll(tilt, tilt.size // 2))
    data["samples"]["pelvis_tilt_deg"] = [*sym, sym[0]]
    spec, _ = gait_from_table(data, where="symmetric lean")
    _, info = evaluate_rollover(BODY, spec, np.array([0.0]))
    assert info.step_length_right_to_left_m == pytest.approx(info.step_length_left_to_right_m,
                                                             rel=1e-3)


def test_check_names_what_is_inconsistent_and_where():
    spec, _ = load_table(TABLE)
    mech = fb.load_mechanism(ROOT / "config" / "mechanism_paper.yaml")
    msgs = [str(i) for i in check_gait(BODY, spec, mech)]
    slide = [m for m in msgs if "front foot slides" in m]
    assert slide and " mm (at t=" in slide[0]
    knee = [m for m in msgs if "outside the mechanism's valid range" in m]
    assert knee and "deg (t=" in knee[0] and "the knee spans" in knee[0]
    assert all(m.startswith("warning: ") for m in msgs)


def right_swing_depth_mm(spec) -> float:
    """How deep check_gait says the right swing foot is in the floor (0 if it does not)."""
    msgs = [str(i) for i in check_gait(BODY, spec)]
    floor = [m for m in msgs if "right swing foot is" in m and "in the floor" in m]
    return float(floor[0].split("swing foot is ")[1].split(" mm")[0]) if floor else 0.0


def test_a_swing_foot_in_the_floor_is_found():
    """Less knee flexion in swing (a straight-legged swing) drives the swing toe into the
    floor: the check says which foot, how deep and when. The trial's own table on the
    paper's (larger) body already grazes the floor with the right swing foot (about 10 mm);
    the straight swing sinks it more than 20 mm deeper."""
    data = table_data()
    spec, _ = gait_from_table(data, where="as measured")
    before = right_swing_depth_mm(spec)
    knee = np.asarray(data["samples"]["knee_flexion_deg"])
    pct = np.asarray(data["samples"]["percent"])
    swing = (pct > 70) & (pct < 90)
    knee[swing] = 5.0
    data["samples"]["knee_flexion_deg"] = list(knee)
    spec, _ = gait_from_table(data, where="stiff")
    depth = right_swing_depth_mm(spec)
    assert depth - before > 20.0, (before, depth)


def test_a_non_periodic_table_is_named():
    data = table_data()
    knee = list(data["samples"]["knee_flexion_deg"])
    knee[-1] += 6.0
    data["samples"]["knee_flexion_deg"] = knee
    _, issues = gait_from_table(data, where="t")
    msg = [str(i) for i in issues if "not one periodic cycle" in str(i)]
    assert msg and "right_knee" in msg[0] and "0 % and" in msg[0]


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.pop("cycle_time_s"), "cycle_time_s"),
    (lambda d: d.pop("stride_length_mm"), "stride_length_mm"),
    (lambda d: d["samples"].update(percent=d["samples"]["percent"][::-1]), "increasing"),
    (lambda d: d["samples"].update(knee_deg=d["samples"]["knee_flexion_deg"]), "knee_deg"),
    (lambda d: d["samples"].pop("pelvis_tilt_deg"), "pelvis_tilt_deg"),
    (lambda d: d["samples"].pop("ankle_dorsiflexion_deg"), "ankle_dorsiflexion_deg"),
    (lambda d: (d.pop("stance_percent"), d.update(events_percent={"right_toe_off": 40})),
     "events_percent"),
    # both: once the events were silently ignored; they may disagree, so neither is chosen
    (lambda d: d.update(events_percent={"left_toe_off": 14.85, "left_heel_strike": 50.0,
                                        "right_toe_off": 60.0}), "not both"),
    (lambda d: d.update(stance_percent=45.0, events_percent=None), "between 50 and 100"),
    (lambda d: d.update(harmonics=40), "harmonics=40"),
    (lambda d: d.update(colour="red"), "colour"),
])
def test_bad_tables_are_refused_by_name(edit, match):
    data = table_data()
    edit(data)
    if data.get("events_percent", 0) is None:
        data.pop("events_percent")
    with pytest.raises(ValueError, match=match):
        gait_from_table(data, where="bad.csv")


def test_a_stance_parameter_over_the_tables_events_is_said():
    data = table_data()
    data.pop("stance_percent")
    data["events_percent"] = {"left_toe_off": 14.85, "left_heel_strike": 50.0,
                              "right_toe_off": 64.85}
    spec, issues = gait_from_table(data, where="t.csv", stance_percent=62.0)
    assert spec.events["right_toe_off"] == pytest.approx(0.62)
    assert any("stance_percent 62 (given as a parameter) replaces" in str(i) for i in issues)


def test_analyze_reads_a_table_and_prints_the_findings(tmp_path, capsys):
    from orthosis_ros.commands import cli

    rc = cli.main(["analyze", "--gait", str(TABLE), "--out", str(tmp_path), "--no-figures"])
    err = capsys.readouterr().err
    assert rc in (0, 3)  # 3: the four-bar cannot follow this knee range (said above it)
    assert "front foot slides" in err and (tmp_path / "trajectory.csv").exists()
