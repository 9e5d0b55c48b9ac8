"""Localize one log: stream it through the node graph (default) or run the batch pipeline.

Streaming: converts a GetSensorData .txt to MCAP in the model's frame (or takes an .mcap), starts
the five nodes on a private ROS_DOMAIN_ID (one that no other ipin-loc graph here holds), plays
the log losslessly (--rate R or --max), collects /projected_pose into EST.csv and stops once
the last row (one every 0.5 s from the first landmark to the end of the log) has arrived. Only
/initialpose is used of the landmarks.
--batch computes the same EST.csv without ROS (the same rows as the graph's). Exits non-zero
with the reason on any failure: a node that died, a timeout, a missing file, a log whose first
landmark lies farther than max_start_distance_m (500 m) from every training position of the
model (a log of another building).
Several phones (`--log A --log B ...` or a folder of logs): one graph per phone, namespaced
/phone_00, /phone_01, ... (with --single-process all of them in one process), played at once,
each written to OUT/<log name>.csv (OUT a folder).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ipin_loc_nodes.commands.errors import CommandError, UsageError
from ipin_loc_nodes.data.estimates import write_est_csv
from ipin_loc_nodes.data.files import OutputError, check_outputs
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.runtime.runner import RunError, phones_of, run_streaming

DEFAULT_LAG_S = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL_DIR', help='trained model')
    parser.add_argument('--log', required=True, type=Path, action='append',
                        metavar='LOG.txt|FILE.mcap|DIR',
                        help='GetSensorData logfile, or an MCAP written by ipin-loc convert; '
                        'repeat it (or give a folder of logs) for several phones at once')
    parser.add_argument('--out', required=True, type=Path, metavar='EST.csv|DIR',
                        help='estimated track (t,x,y,z,floor,lat,lon every 0.5 s); with '
                        'several logs a folder: DIR/<log name>.csv each')
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=None, metavar='R',
                       help='replay speed, log seconds per wall second (default: --max)')
    speed.add_argument('--max', action='store_true', help='replay as fast as the graph takes it')
    parser.add_argument('--record', type=Path, metavar='OUT.mcap',
                        help="also record the graph's outputs, /diagnostics and /tf to this MCAP")
    parser.add_argument('--batch', action='store_true',
                        help='no ROS: run the same core objects in one process')
    parser.add_argument('--stages', action='store_true',
                        help='also write one CSV per stage next to EST.csv, same columns: '
                        'EST.kf.csv (Kalman fusion, before projection; both paths) and, with '
                        '--batch, EST.pdr.csv (dead reckoning from the initial pose), '
                        'EST.wifi.csv (WiFi fixes) and EST.projected.csv')
    parser.add_argument('--plot', action='store_true', help='also write EST.png (needs POSI)')
    parser.add_argument('--params', type=Path, metavar='FILE', help='ROS parameter YAML')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help='ROS_DOMAIN_ID of the graph (default: a random one that no other '
                        'ipin-loc graph on this machine holds)')
    parser.add_argument('--lag', type=float, default=DEFAULT_LAG_S, metavar='S',
                        help='accepted and unused (older scripts pass it): the graph replays '
                        "the log, and kalman_fusion's replay mode ends on in-band marks, "
                        'never on a wall-clock lag')
    parser.add_argument('--duration', type=float, metavar='S',
                        help='stream only the first S seconds of each log (a benchmark)')
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='give up after S wall seconds (default: from the log length)')
    parser.add_argument('--single-process', action='store_true',
                        help='all five nodes in one process on one executor (same output)')
    parser.add_argument('--quiet', action='store_true', help="hide the nodes' log lines")
    parser.add_argument('--no-progress', dest='progress', action='store_false',
                        help='no [run] / [play] progress lines on stderr')


def run(args: argparse.Namespace) -> int:
    if args.rate is not None and args.rate <= 0:
        print('ipin-loc run: --rate must be > 0', file=sys.stderr)
        return 2
    logs = []
    for path in args.log:
        found = sorted(path.glob('*.txt')) or sorted(path.glob('*.mcap')) if path.is_dir() \
            else [path]
        logs += found
        if not found or not all(p.is_file() for p in found):
            print(f'ipin-loc run: log not found: {path}', file=sys.stderr)
            return 2
    if len(logs) > 1 and args.record:
        print('ipin-loc run: --record takes one log', file=sys.stderr)
        return 2
    try:
        model = Model.load(args.model)
    except BundleError as exc:
        print(f'ipin-loc run: {exc}', file=sys.stderr)
        return 2
    if args.plot and any(p.suffix == '.mcap' for p in logs):
        print('ipin-loc run: --plot needs the .txt log (its landmarks)', file=sys.stderr)
        return 2
    outs = [phone.out for phone in phones_of(logs, args.out)]
    try:  # before anything is written: no output over a log, no two logs into one CSV
        check_outputs(logs, outs + [args.record] * bool(args.record), logs + ['--record'])
    except OutputError as exc:
        raise UsageError(str(exc)) from None
    try:
        if args.batch:
            status = 0
            for log, out in zip(logs, outs):
                status = status or _run_batch(argparse.Namespace(**{**vars(args), 'log': log,
                                                                    'out': out}), model)
        else:
            try:
                results = run_streaming(argparse.Namespace(**{**vars(args), 'log': logs}),
                                        model)
            except RunError as exc:
                print(f'ipin-loc run: {exc}', file=sys.stderr)
                return 1
            for result in results:
                print(result.summary())
            status = 0
    except KeyboardInterrupt:
        print('ipin-loc run: interrupted', file=sys.stderr)
        return 130
    except BundleError as exc:  # a component read on first use (a damaged file)
        raise CommandError(str(exc)) from None
    for log, out in zip(logs, outs):
        if status == 0 and args.plot:
            from ipin_loc_nodes.commands import plot  # on purpose: matplotlib, only for --plot

            status = plot.run(argparse.Namespace(log=log, est=out, model=None,
                                                 out=out.with_suffix('.png')))
    return status


def _run_batch(args: argparse.Namespace, model: Model) -> int:
    # on purpose: the batch path (filterpy, scipy) is not what a streaming run needs
    from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
    from ipin_loc_nodes.offline.stages import write_stage_csvs

    if args.log.suffix == '.mcap':
        print('ipin-loc run: --batch needs the GetSensorData .txt log', file=sys.stderr)
        return 2
    try:
        log = parse_logfile(args.log)
        log.require_motion_sensors()  # else '0 rows' says nothing of why
        result = run_batch(Localizer.from_model(model), log)
    except (LogfileError, ValueError) as exc:
        print(f'ipin-loc run: {exc}', file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_est_csv(args.out, result.estimates)
    if args.stages:
        write_stage_csvs(args.out, result, model.frame)
    print(f'ipin-loc run --batch: {len(result.estimates)} rows -> {args.out}')
    return 0
