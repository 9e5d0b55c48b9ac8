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
import json
import sys
from pathlib import Path

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.bag.format import McapFormatError
from ipin_loc_nodes.bag.reader import read_summary
from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.commands.options import domain_id, positive, speed_options
from ipin_loc_nodes.data.estimates import write_est_csv
from ipin_loc_nodes.data.files import OutputError, check_outputs
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.runtime.runner import RunError, phones_of, run_streaming


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL_DIR', help='trained model')
    parser.add_argument('--log', required=True, type=Path, action='append',
                        metavar='LOG.txt|FILE.mcap|DIR',
                        help='GetSensorData logfile, or an MCAP written by ipin-loc convert '
                        '--model; repeat it (or give a folder of logs) for several phones at '
                        'once')
    parser.add_argument('--out', required=True, type=Path, metavar='EST.csv|DIR',
                        help='estimated track (t,x,y,z,floor,lat,lon every 0.5 s); with '
                        'several logs a folder: DIR/<log name>.csv each')
    speed_options(parser, None, 'replay as fast as the graph takes it (lossless)')
    parser.add_argument('--record', type=Path, metavar='OUT.mcap',
                        help="also record the graph's outputs, /diagnostics and /tf to this MCAP")
    parser.add_argument('--batch', action='store_true',
                        help='no ROS: run the same core objects in one process')
    parser.add_argument('--stages', action='store_true',
                        help='also write a CSV per stage next to EST.csv, same columns: '
                        'EST.kf.csv (Kalman fusion before projection) and, with --batch only, '
                        'EST.pdr.csv (dead reckoning from the initial pose), EST.wifi.csv '
                        '(WiFi fixes) and EST.projected.csv')
    parser.add_argument('--plot', action='store_true', help='also write EST.png (needs POSI)')
    parser.add_argument('--params', type=Path, metavar='FILE', help='ROS parameter YAML')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help='ROS_DOMAIN_ID of the graph (default: a random one that no other '
                        'ipin-loc graph on this machine holds)')
    parser.add_argument('--lag', type=float, default=None, metavar='S',
                        help='no effect (kept for old scripts): run always waits for slow '
                        "inputs on the stream marks; kalman_fusion's lag parameter applies to "
                        'live graphs only')
    parser.add_argument('--duration', type=float, metavar='S',
                        help='stream only the first S seconds of each log (a benchmark)')
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='give up after S wall seconds (default: from the log length)')
    parser.add_argument('--single-process', action='store_true',
                        help='all five nodes in one process on one executor (same output)')
    parser.add_argument('--quiet', action='store_true', help="hide the nodes' log lines")
    parser.add_argument('--no-progress', dest='progress', action='store_false',
                        help='no [run] / [play] progress lines on stderr')


def check_arguments(args: argparse.Namespace) -> list[Path]:
    """The logs to run; UsageError / CommandError before anything is started or written."""
    positive('--rate', args.rate)
    positive('--duration', args.duration)
    positive('--timeout', args.timeout)
    domain_id(args.domain_id)
    if args.lag is not None:  # kept for old scripts: kalman_fusion waits on the stream marks
        print('ipin-loc run: warning: --lag has no effect (run waits on the stream marks)',
              file=sys.stderr)
    logs = []
    for path in args.log:
        if not path.exists():
            raise CommandError('no such log, MCAP or folder', path)
        found = (sorted(path.glob('*.txt')) or sorted(path.glob('*.mcap'))) if path.is_dir() \
            else [path]
        if not found:
            raise CommandError('no .txt or .mcap log in folder', path)
        if not all(p.is_file() for p in found):
            raise CommandError('not a log file', next(p for p in found if not p.is_file()))
        logs += found
    if len(logs) > 1 and args.record:
        raise UsageError('--record takes one log')
    if args.plot and any(p.suffix == '.mcap' for p in logs):
        raise UsageError('--plot needs the .txt log (its landmarks)')
    if args.batch and any(p.suffix == '.mcap' for p in logs):
        raise UsageError('--batch needs the GetSensorData .txt log')
    if args.params is not None and not args.params.is_file():
        raise CommandError('parameter file not found', args.params)
    return logs


def run(args: argparse.Namespace) -> int:
    logs = check_arguments(args)
    try:
        model = Model.load(args.model)
    except BundleError as exc:
        raise failure(exc) from None
    for log in logs:
        if log.suffix == '.mcap':
            check_mcap_frame(log, model.frame)
    outs = [phone.out for phone in phones_of(logs, args.out)]
    try:  # before anything is written: no output over a log, no two logs into one CSV
        check_outputs(logs, outs + [args.record] * bool(args.record), logs + ['--record'])
    except OutputError as exc:
        raise UsageError(str(exc)) from None
    try:
        if args.batch:
            for log, out in zip(logs, outs):
                _run_batch(argparse.Namespace(**{**vars(args), 'log': log, 'out': out}), model)
        else:
            try:
                results = run_streaming(argparse.Namespace(**{**vars(args), 'log': logs}),
                                        model)
            except RunError as exc:
                raise failure(exc) from None
            for result in results:
                print(result.summary())
    except KeyboardInterrupt:
        print('ipin-loc run: interrupted', file=sys.stderr)
        return 130
    except BundleError as exc:  # a component read on first use (a damaged file)
        raise failure(exc) from None
    for log, out in zip(logs, outs):
        if args.plot:
            from ipin_loc_nodes.commands import plot  # on purpose: matplotlib, only for --plot

            plot.run(argparse.Namespace(log=log, est=out, model=None, out=out.with_suffix('.png')))
    return 0


def check_mcap_frame(path: Path, frame: LocalFrame) -> None:
    """An MCAP of `ipin-loc convert` names the datum of its poses: it must be the model's, or
    the graph would start off by the shift between the two frames (a log converted with
    --log-frame). A recording without that record is taken as it is."""
    try:
        datum = read_summary(path).metadata.get('ipin_loc', {}).get('datum')
    except (McapFormatError, OSError) as exc:
        raise failure(exc) from None
    if datum and LocalFrame.from_dict(json.loads(datum)) != frame:
        raise CommandError("its poses are in another frame than the model's (convert it with "
                           '--model MODEL_DIR)', path)


def _run_batch(args: argparse.Namespace, model: Model) -> None:
    # on purpose: the batch path (filterpy, scipy) is not what a streaming run needs
    from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
    from ipin_loc_nodes.offline.stages import write_stage_csvs

    try:
        log = parse_logfile(args.log)
        log.require_motion_sensors()  # else '0 rows' says nothing of why
        result = run_batch(Localizer.from_model(model), log)
    except (LogfileError, ValueError) as exc:
        raise failure(exc) from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_est_csv(args.out, result.estimates)
    if args.stages:
        write_stage_csvs(args.out, result, model.frame)
    print(f'ipin-loc run --batch: {len(result.estimates)} rows -> {args.out}')
