"""Robust design over a set of gaits (issue 12 item 5): cadences of the default gait, or any
gait files (imported gaits plug in as files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from orthosis_ros.core import optimizer as op
from orthosis_ros.ros.paths import RUN_GAIT_FILE

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"
ARGS = (CONFIG / "body.yaml", CONFIG / "gait_reduced.yaml", CONFIG / "optimizer.yaml")


def test_the_set_problem_is_the_worst_case_of_its_gaits() -> None:
    gait = CONFIG / "gait_reduced.yaml"
    both = op.problem_from_files(*ARGS, gaits=[(gait, 7.0), (gait, 9.0)])
    alone = [op.problem_from_files(*ARGS, gaits=[(gait, t)]) for t in (7.0, 9.0)]
    assert [label for label, _ in both.gait_cases] == ["gait_reduced.yaml @ 7 s",
                                                       "gait_reduced.yaml @ 9 s"]
    rng = np.random.default_rng(2)
    x = both.lower + rng.random((400, 5)) * (both.upper - both.lower)
    m, parts = both.fast_metrics(x), [p.fast_metrics(x) for p in alone]
    ok = m.assembled & parts[0].assembled & parts[1].assembled
    assert ok.sum() > 20
    # reference: the two single-gait problems, each scored by the same kernel
    assert_allclose(m.objective_nm[ok],
                    np.maximum(parts[0].objective_nm, parts[1].objective_nm)[ok], rtol=1e-12)
    assert_allclose(m.max_pinion_speed_rad_s[ok],
                    np.maximum(parts[0].max_pinion_speed_rad_s,
                               parts[1].max_pinion_speed_rad_s)[ok], rtol=1e-12)
    # the faster cadence needs the faster pinion: 9/7 of the knee rates, same angles
    assert_allclose(parts[0].max_pinion_speed_rad_s[ok] / parts[1].max_pinion_speed_rad_s[ok],
                    9.0 / 7.0, rtol=1e-9)
    # feasible on the set means feasible on each gait
    assert np.all(parts[0].feasible[m.feasible] & parts[1].feasible[m.feasible])
    # the RMS is over both gaits' samples, each gait weighing half
    assert_allclose(m.rms_pinion_torque_nm[ok] ** 2,
                    0.5 * (parts[0].rms_pinion_torque_nm ** 2
                           + parts[1].rms_pinion_torque_nm ** 2)[ok], rtol=1e-9)


def test_gaits_in_the_optimizer_config(tmp_path: Path) -> None:
    data = yaml.safe_load((CONFIG / "optimizer.yaml").read_text())
    data["gaits"] = [{"file": "gait_reduced.yaml", "cycle_times_s": [7.0, 8.0]}]
    for name in ("mechanism_paper.yaml", "gait_reduced.yaml"):
        (tmp_path / name).write_text((CONFIG / name).read_text())
    path = tmp_path / "optimizer.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = op.load_optimizer_config(path)
    assert cfg.gaits == ((str(tmp_path / "gait_reduced.yaml"), 7.0),
                         (str(tmp_path / "gait_reduced.yaml"), 8.0))
    problem = op.problem_from_files(CONFIG / "body.yaml", CONFIG / "gait_reduced.yaml", path)
    assert len(problem.gait_cases) == 2
    data["gaits"] = [{"fil": "gait_reduced.yaml"}]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r"gaits\[0\]\.fil: unknown key; did you mean 'file'"):
        op.load_optimizer_config(path)
    data["gaits"] = [{"file": "gait_reduced.yaml", "cycle_times_s": [0.1]}]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r"gaits\[0\]\.cycle_times_s: 0\.1 outside"):
        op.load_optimizer_config(path)


def test_cli_reports_per_gait(tmp_path: Path) -> None:
    out = tmp_path / "opt"
    proc = subprocess.run(
        [sys.executable, "-m", "orthosis_ros.commands.cli", "optimize", "--population", "40",
         "--generations", "10", "--cycle-times", "7", "9", "--out", str(out), "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    per_gait = report["verification_per_gait"]
    # optimize's gait: the run's (ros.paths.RUN_GAIT_FILE) at each cycle time
    assert [v["gait"] for v in per_gait] == [f"{RUN_GAIT_FILE} @ 7 s", f"{RUN_GAIT_FILE} @ 9 s"]
    assert report["verified_on_every_gait"] == all(v["ok"] for v in per_gait)
    # one design, one knee range: the same dead-point margin on both cadences
    assert per_gait[0]["dead_point_margin_deg"] == pytest.approx(
        per_gait[1]["dead_point_margin_deg"], abs=1e-9)
    assert per_gait[0]["max_pinion_speed_rpm"] == pytest.approx(
        9 / 7 * per_gait[1]["max_pinion_speed_rpm"], rel=1e-6)


def test_an_imported_lab_table_joins_the_gait_set() -> None:
    # issue 12 item 5 with issue 10's import: the extremes check reads the gait through the
    # analysis' contact dispatch, so a rollover gait is scored on the same knee motion that
    # orthosis analyze sees (before, evaluate_gait refused it)
    from orthosis_ros.core.analysis import gait_samples
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.core.gait_extremes import knee_extremes, knee_states

    body = load_body(REPO / "config" / "body.yaml")
    gait = load_gait(REPO / "docs" / "gait_table_example.yaml")
    assert gait.contact_model == "rollover"
    t = np.linspace(0.0, gait.cycle_time_s, 97, endpoint=False)
    q, qd, _ = knee_states(body, gait, t)
    g = gait_samples(body, gait, t)
    assert_allclose(q, g.q[:, [2, 5]].T, rtol=0, atol=1e-12)  # right_knee, left_knee columns
    assert_allclose(qd, g.qd[:, [2, 5]].T, rtol=0, atol=1e-12)
    ext = knee_extremes(body, gait)
    lo, hi = ext.angle_range_rad  # the continuous range covers every sample of both knees
    assert lo <= q.min() + 1e-12 and hi >= q.max() - 1e-12
