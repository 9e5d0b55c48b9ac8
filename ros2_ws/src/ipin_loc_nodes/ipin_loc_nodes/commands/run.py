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
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ipin_loc_nodes.commands import plot
from ipin_loc_nodes.data.estimates import write_est_csv
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
from ipin_loc_nodes.offline.stages import write_stage_csvs
from ipin_loc_nodes.runtime.runner import RunError, run_streaming

DEFAULT_LAG_S = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL_DIR', help='trained model')
    parser.add_argument('--log', required=True, type=Path, metavar='LOG.txt|FILE.mcap',
                        help='GetSensorData logfile, or an MCAP written by ipin-loc convert')
    parser.add_argument('--out', required=True, type=Path, metavar='EST.csv',
                        help='estimated track (t,x,y,z,floor,lat,lon every 0.5 s)')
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
                        help=f'kalman_fusion lag parameter (default {DEFAULT_LAG_S:g} s)')
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='give up after S wall seconds (default: from the log length)')
    parser.add_argument('--quiet', action='store_true', help="hide the nodes' log lines")
    parser.add_argument('--no-progress', dest='progress', action='store_false',
                        help='no [run] / [play] progress lines on stderr')


def run(args: argparse.Namespace) -> int:
    if args.rate is not None and args.rate <= 0:
        print('ipin-loc run: --rate must be > 0', file=sys.stderr)
        return 2
    if not args.log.is_file():
        print(f'ipin-loc run: log not found: {args.log}', file=sys.stderr)
        return 2
    try:
        model = Model.load(args.model)
    except BundleError as exc:
        print(f'ipin-loc run: {exc}', file=sys.stderr)
        return 2
    if args.plot and args.log.suffix == '.mcap':
        print('ipin-loc run: --plot needs the .txt log (its landmarks)', file=sys.stderr)
        return 2
    try:
        if args.batch:
            status = _run_batch(args, model)
        else:
            try:
                print(run_streaming(args, model).summary())
            except RunError as exc:
                print(f'ipin-loc run: {exc}', file=sys.stderr)
                return 1
            status = 0
    except KeyboardInterrupt:
        print('ipin-loc run: interrupted', file=sys.stderr)
        return 130
    if status == 0 and args.plot:
        status = plot.run(argparse.Namespace(log=args.log, est=args.out, model=None,
                                             out=args.out.with_suffix('.png')))
    return status


def _run_batch(args: argparse.Namespace, model: Model) -> int:
    if args.log.suffix == '.mcap':
        print('ipin-loc run: --batch needs the GetSensorData .txt log', file=sys.stderr)
        return 2
    try:
        result = run_batch(Localizer.from_model(model), parse_logfile(args.log))
    except (LogfileError, ValueError) as exc:
        print(f'ipin-loc run: {exc}', file=sys.stderr)
        return 1
    write_est_csv(args.out, result.estimates)
    if args.stages:
        write_stage_csvs(args.out, result, model.frame)
    print(f'ipin-loc run --batch: {len(result.estimates)} rows -> {args.out}')
    return 0
