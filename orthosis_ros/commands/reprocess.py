"""``orthosis reprocess BAG``: arguments and the printed summary (the work is
:func:`orthosis_ros.recording.reprocess.reprocess_bag`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..recording.reprocess import COLUMNS, reprocess_bag

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag folder or .mcap with joint_states and gait/reference")
    parser.add_argument("-o", "--out", default=None,
                        help="output bag folder (default: <bag>_reprocessed; must not exist)")
    parser.add_argument("--csv", default=None, help="CSV path (default: <out>.csv)")


def run(args: argparse.Namespace) -> int:
    src = Path(args.bag)
    out = Path(args.out) if args.out else src.with_name(src.name.removesuffix(".mcap")
                                                        + "_reprocessed")
    if out.exists():
        raise FileExistsError(f"output bag {out} exists")
    csv = Path(args.csv) if args.csv else out.with_name(out.name + ".csv")
    result, timing = reprocess_bag(src, out, csv)
    s = result.states
    duration = (s.log_time_ns[-1] - s.log_time_ns[0]) * 1e-9
    c = {name: i for i, name in enumerate(COLUMNS)}
    tab = result.table
    print(f"reprocessed {s.stamp_ns.size} joint states ({duration:.2f} s of bag) in "
          f"{timing['total'] * 1e3:.1f} ms ({duration / timing['total']:.0f}x real time); "
          f"model from {'the bag' if timing['from_bag'] else 'config/'}")
    print(f"  body: {timing['device_note']}")
    if s.unpaired:
        print(f"  {s.unpaired} joint states had no gait/reference of the same stamp: dropped",
              file=sys.stderr)
    peak = np.abs(tab[:, [c["tau_right_knee_nm"], c["tau_left_knee_nm"]]]).max(axis=0)
    print(f"  peak knee torque: right {peak[0]:.2f} N m, left {peak[1]:.2f} N m; "
          f"minimum DBM {1e3 * tab[:, c['dbm_m']].min():.1f} mm")
    print(f"  wrote {out} and {csv}")
    return 0
