"""``orthosis analyze``: the paper's whole analysis on one gait, written to files.

Loads a body, a gait and a four-bar mechanism, runs :func:`orthosis_ros.core.analysis.analyze_gait`
and writes into ``--out``:

* ``trajectory.csv``: one row per sample (columns in
  :func:`orthosis_ros.core.analysis_report.trajectory_columns`);
* ``model.yaml``: the resolved parameters, SI, unit in every key;
* ``summary.json``: peak torques, A.A.P. saving, pinion speed, energy, DBM, with the paper's
  numbers alongside; the device's mass and the peak knee torque with and without it; the spans
  where the mechanism cannot follow the gait;
* PNG figures like the paper's Figs 4-16 (unless ``--no-figures``).

The orthosis's own mass (``config/device.yaml``, :mod:`.core.device`) is folded into the body
unless ``--no-device``: the motor has to carry the brace. The peak knee torque is printed with
and without it either way.

Exit status: 0 when everything was written and the mechanism follows the whole gait; 3
(:data:`EXIT_MECHANISM_LIMIT`) when everything was written but the knee leaves the four-bar's
range somewhere (past a dead point, or no assembly at all). Those spans are reported on
stderr and in ``summary.json`` (``mechanism_limits``); ``trajectory.csv`` has ``nan`` in the
``pinion_*``, ``transmission_angle_*`` and ``electrical_*_pinion`` columns there, and the
figures leave gaps. Transmission-angle spans below ``--min-transmission-angle`` are warnings
only (status 0). 2 is a configuration or usage error (nothing written).

Plain Python: no rclpy. The numbers and tables are
:mod:`orthosis_ros.core.analysis_report`'s; here: the options, loading, files and headline.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from ..core import fourbar as fb
from ..core.analysis import COPPER_LOSS_K_W_PER_NM2, GaitAnalysis, analyze_gait
from ..core.analysis_report import (PAPER, device_mapping, mechanism_limit_spans,
                                    model_mapping, peak_knee_nm, stance_knee_peaks_deg,
                                    summarize, trajectory_table)
from ..core.body import load_body
from ..core.device import body_with_device, device_parts, load_device
from ..core.gait import GaitSpec, load_gait
from ..ros.paths import DEFAULT_GAIT_FILE, config_path

__all__ = ["EXIT_MECHANISM_LIMIT", "sample_grid", "write_trajectory", "add_arguments", "run"]

#: Exit status when every output was written but the mechanism cannot follow the gait somewhere.
EXIT_MECHANISM_LIMIT = 3


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 and finite, got {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``orthosis analyze``."""
    parser.add_argument("--body", type=Path, default=None,
                        help="body YAML (default: the package's config/body.yaml)")
    parser.add_argument("--gait", type=Path, default=None,
                        help="gait: YAML knot table, CSV of sampled angles, or a normalised "
                        "lab table (CSV/YAML, percent of cycle; see README) "
                        f"(default: config/{DEFAULT_GAIT_FILE}; the paper-contact crouch gait: "
                        "config/gait_reduced.yaml)")
    parser.add_argument("--mechanism", type=Path, default=None,
                        help="four-bar mechanism YAML (default: config/mechanism_paper.yaml)")
    parser.add_argument("--cycle-time", type=_positive_float, default=None, metavar="S",
                        help="gait cycle time in s, overriding the gait's (knots are scaled)")
    parser.add_argument("--dt", type=_positive_float, default=None, metavar="S",
                        help="sample step in s (default: the gait's, 0.04); must divide the "
                        "cycle time into whole steps (else an error names the nearest steps "
                        "that do)")
    parser.add_argument("--flat-foot-fraction", type=_positive_float, default=None,
                        metavar="F", help="end of the flat-foot phase, fraction of a half "
                        "cycle (default: the gait's; a CSV gait has none and takes 0.75)")
    parser.add_argument("--double-support-fraction", type=_positive_float, default=None,
                        metavar="F", help="start of double support, fraction of a half cycle "
                        "(default: the gait's; a CSV gait takes 1.0, i.e. none)")
    parser.add_argument("--load-sharing", choices=("smooth", "equal"), default=None,
                        help="double support: smooth load transfer or the paper's equal split "
                        "(default: the gait's; equal unless it says otherwise, smooth for a "
                        "lab table)")
    parser.add_argument("--cycles", type=_positive_int, default=1,
                        help="number of gait cycles to sample (default 1)")
    parser.add_argument("--margin-mm", type=_nonnegative_float, default=20.0,
                        help="DBM stability margin in mm (default 20)")
    parser.add_argument("--copper-k", type=_nonnegative_float, default=COPPER_LOSS_K_W_PER_NM2,
                        metavar="K", help="motor copper-loss constant K in W/(N m)^2, "
                        f"paper eq. 10 (default {COPPER_LOSS_K_W_PER_NM2})")
    parser.add_argument("--device", type=Path, default=None,
                        help="orthosis parts YAML whose mass and inertia are folded into the "
                        "body (default: config/device.yaml)")
    parser.add_argument("--no-device", action="store_true",
                        help="leave the orthosis's own mass out (the paper's analysis)")
    parser.add_argument("--min-transmission-angle", type=_nonnegative_float, default=40.0,
                        metavar="DEG", help="report spans where the four-bar's transmission "
                        "angle leaves DEG..180-DEG (default 40, as config/optimizer.yaml)")
    parser.add_argument("--out", type=Path, default=Path("out/analyze"),
                        help="output directory (default out/analyze)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _progress(message: str) -> None:
    print(f"orthosis analyze: {message}", file=sys.stderr, flush=True)


def _load_mechanism(path: Path) -> fb.FourBarDesign:
    try:
        return fb.load_mechanism(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"mechanism config not found: {path}") from None
    except (ValueError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: {' '.join(str(exc).split())}") from None


def sample_grid(gait: GaitSpec, dt_s: float, cycles: int) -> NDArray[np.float64]:
    """Times ``0, dt, ..., cycles * T`` (s); ``dt`` must divide the cycle time ``T``."""
    steps = cycles * gait.cycle_time_s / dt_s
    n = int(round(steps))
    if n < 1 or abs(steps - n) > 1e-9 * max(1.0, steps):
        per_cycle = gait.cycle_time_s / dt_s
        near = sorted({gait.cycle_time_s / k for k in (math.floor(per_cycle),
                                                        math.ceil(per_cycle)) if k >= 1})
        raise ValueError(
            f"--dt {dt_s:g} s does not divide the cycle time {gait.cycle_time_s:g} s into "
            "whole steps (energy per cycle and A.A.P. need whole cycles); nearest that do: "
            + " or ".join(f"{d:.6g} s" for d in near)
        )
    return np.arange(n + 1) * dt_s


def write_trajectory(path: Path, a: GaitAnalysis) -> None:
    """Write ``trajectory.csv``; floats in ``repr`` (shortest round-trip) precision."""
    table = trajectory_table(a)
    names = list(table)
    text_cols = {"stance", "contact"}
    columns = [
        [str(v) for v in table[c]] if c in text_cols else [repr(float(v)) for v in table[c]]
        for c in names
    ]
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(names)
        writer.writerows(zip(*columns))


def _num(value: float | None, spec: str = ".2f") -> str:
    """A summary number for the headline; "n/a" where it does not exist (NaN in the core)."""
    return "n/a" if value is None else format(value, spec)


def _headline(summary: dict[str, Any]) -> str:
    o, st = summary["overall"], summary["stability"]
    e = o["energy_per_cycle_both_knees_j"]
    mu = o["transmission_angle_range_deg"]
    dev = summary["device"]
    lines = [
        f"knee |tau| max without mechanism: {_num(o['max_abs_torque_without_nm'])} N m "
        f"(paper {PAPER['max_abs_knee_torque_without_nmm'] / 1e3:.2f}, a model without the "
        "device's mass)",
        f"  the orthosis's own mass {dev['mass_kg']:.2f} kg "
        f"({'included' if dev['included'] else 'left out, --no-device'}): knee |tau| max "
        f"{_num(dev['peak_knee_torque_with_device_nm'])} N m with it, "
        f"{_num(dev['peak_knee_torque_without_device_nm'])} N m without",
        f"pinion |tau| max with mechanism:  {_num(o['max_abs_torque_with_nm'])} N m "
        f"(paper {PAPER['max_abs_knee_torque_with_nmm'] / 1e3:.2f}), ratio "
        f"{_num(o['max_torque_ratio'], '.4f')} (paper {PAPER['max_torque_ratio']:.4f})",
        f"A.A.P. saving: {_num(o['aap_saving_percent'], '.1f')} % "
        f"(paper {PAPER['aap_saving_percent']:.0f} %); mechanism valid throughout: "
        f"{o['mechanism_valid']}",
        f"pinion peak speed {_num(o['peak_pinion_speed_rpm'], '.1f')} rpm; transmission angle "
        f"{_num(mu[0], '.1f')}..{_num(mu[1], '.1f')} deg",
        f"energy per cycle, both knees: direct {_num(e['direct'], '.1f')} J, geared "
        f"{_num(e['geared'], '.1f')} J (no regeneration: {_num(e['direct_no_regen'], '.1f')} J "
        f"vs {_num(e['geared_no_regen'], '.1f')} J)",
        f"DBM min {_num(st['min_dbm_mm'], '.1f')} mm at t={_num(st['min_dbm_time_s'])} s "
        f"({st['min_dbm_contact']}); stable (DBM >= {st['margin_mm']:g} mm): {st['stable']}",
    ]
    g = summary.get("gait")
    if g is not None:
        with_nm = _num(dev["peak_knee_torque_with_device_nm"], ".1f")
        without_nm = _num(dev["peak_knee_torque_without_device_nm"], ".1f")
        lines.insert(0, f"peak knee torque {with_nm} N m with the orthosis's mass, {without_nm}"
                     f" N m without; the paper: "
                     f"{PAPER['max_abs_knee_torque_without_nmm'] / 1e3:.1f}"
                     f" N m ({Path(g['file']).name}, stance knee peak flexion "
                     + (f"{g['loading_single_support_knee_peak_flexion_deg']:.1f} deg to the "
                        "other heel strike, "
                        if g.get("loading_single_support_knee_peak_flexion_deg") is not None
                        else "")
                     + f"{g['stance_knee_peak_flexion_deg']:.1f} deg to toe-off, at the "
                     "samples)")
    lim = summary["mechanism_limits"]
    if lim["spans"]:
        counts = {k: sum(1 for sp in lim["spans"] if sp["limit"] == k)
                  for k in ("dead_point", "assembly", "transmission_angle")}
        lines.append("mechanism limits: " + ", ".join(
            f"{n} {k.replace('_', ' ')} span(s)" for k, n in counts.items() if n)
            + " (listed on stderr and in summary.json)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the analysis with parsed ``args``; returns the exit status (see the module doc)."""
    paths = {
        "body": args.body or config_path("body.yaml"),
        "gait": args.gait or config_path(DEFAULT_GAIT_FILE),
        "mechanism": args.mechanism or config_path("mechanism_paper.yaml"),
        "device": args.device or config_path("device.yaml"),
    }
    if args.no_device and args.device is not None:
        raise ValueError("--device and --no-device exclude each other")
    _progress(f"loading {paths['body']}, {paths['gait']}, {paths['mechanism']}, "
              f"{paths['device']}")
    bare = load_body(paths["body"])
    gait = load_gait(paths["gait"])
    native_dt = gait.sample_dt_s
    phases = {
        "flat_foot_fraction": args.flat_foot_fraction,
        "double_support_fraction": args.double_support_fraction,
    }
    if args.load_sharing is not None:
        phases["load_sharing"] = args.load_sharing
    phases = {k: v for k, v in phases.items() if v is not None}
    if phases:
        # splines={} so the new spec builds its own instead of refilling the old one's dict
        gait = dataclasses.replace(gait, **phases, splines={})
    if args.cycle_time is not None:
        gait = gait.with_cycle_time(args.cycle_time)
    mech = _load_mechanism(paths["mechanism"])
    if mech.population_size is not None:
        raise ValueError(f"{paths['mechanism']}: holds a population; analyze needs one design")
    if args.min_transmission_angle > 90.0:
        raise ValueError(f"--min-transmission-angle must lie in 0..90 deg, got "
                         f"{args.min_transmission_angle:g}")
    parts = device_parts(load_device(paths["device"]), bare, mech)
    dressed = body_with_device(bare, parts)
    body = bare if args.no_device else dressed
    t = sample_grid(gait, args.dt or native_dt, args.cycles)
    margin_m = 1e-3 * args.margin_mm
    from ..core.gait_import import check_gait

    for issue in check_gait(body, gait, mech):
        _progress(str(issue))

    _progress(f"computing {t.size} samples over {t[-1]:g} s "
              f"({args.cycles} cycle(s) of {gait.cycle_time_s:g} s, step {t[1] - t[0]:g} s)"
              f", orthosis mass {'included' if not args.no_device else 'left out'}")
    a = analyze_gait(body, gait, mech, t, stability_margin_m=margin_m,
                     copper_loss_k=args.copper_k)
    other = analyze_gait(dressed if args.no_device else bare, gait, None, t)
    spans, fine_dt = mechanism_limit_spans(body, gait, mech, t,
                                           math.radians(args.min_transmission_angle))
    summary = summarize(a, mech, args.cycles)
    dev = device_mapping(parts, not args.no_device)
    summary["device"] = {
        "included": dev["included"],
        "mass_kg": dev["mass_kg"],
        "peak_knee_torque_with_device_nm": peak_knee_nm(other if args.no_device else a),
        "peak_knee_torque_without_device_nm": peak_knee_nm(a if args.no_device else other),
    }
    summary["gait"] = {
        "file": str(paths["gait"]),
        "contact_model": gait.contact_model,
        **stance_knee_peaks_deg(gait, a),
    }
    summary["mechanism_limits"] = {
        "min_transmission_angle_deg": args.min_transmission_angle,
        "checked_every_s": fine_dt,
        "follows_the_gait": not any(sp.limit in ("dead_point", "assembly") for sp in spans),
        "spans": [sp.to_mapping() for sp in spans],
    }

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    _progress(f"writing trajectory.csv, model.yaml, summary.json to {out}")
    write_trajectory(out / "trajectory.csv", a)
    model = model_mapping(body, gait, mech, t, margin_m=margin_m, copper_k=args.copper_k,
                          cycles=args.cycles, paths=paths)
    model["device"] = dev
    (out / "model.yaml").write_text(
        "# Resolved parameters of `orthosis analyze` (SI units; the unit is in each key).\n"
        + yaml.safe_dump(model, sort_keys=False, width=99)
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    if not args.no_figures:
        from .figures import write_figures

        _progress("writing figures")
        for name in write_figures(a, out, margin_m=margin_m):
            _progress(f"  {out / name}")
    print(_headline(summary))
    for sp in spans:
        _progress(f"warning: {sp.one_line()}")
    _progress(f"done: {out}")
    if not summary["mechanism_limits"]["follows_the_gait"]:
        _progress("the mechanism cannot follow the gait everywhere (spans above); every output "
                  f"was written, exit status {EXIT_MECHANISM_LIMIT}")
        return EXIT_MECHANISM_LIMIT
    return 0
