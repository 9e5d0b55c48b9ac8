"""Draw one log's trajectory: its landmarks and an EST.csv track, and with --model every stage
(PDR, WiFi fixes with 1-sigma ellipses, Kalman fusion, projected) from a batch run. One panel
per floor, metres on both axes, equal aspect."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.data.estimates import EstimatesError, read_est_csv
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.data.landmarks import frame_for_logs, landmarks_of
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.offline.evaluation import stage_errors
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
from ipin_loc_nodes.offline.plotting import plot_trajectory
from ipin_loc_nodes.offline.stages import Track, stage_tracks


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--log', required=True, type=Path, metavar='LOG.txt',
                        help='GetSensorData logfile with its landmarks')
    parser.add_argument('--est', type=Path, metavar='EST.csv', help='estimated track to draw')
    parser.add_argument('--model', metavar='MODEL_DIR',
                        help='also run the batch pipeline and draw every stage')
    parser.add_argument('--out', required=True, type=Path, metavar='OUT.png',
                        help='the PNG to write (its folder is created)')


def run(args: argparse.Namespace) -> int:
    if args.est is None and args.model is None:
        raise UsageError('give --est, --model or both')
    try:
        log = parse_logfile(args.log)
        est = read_est_csv(args.est) if args.est else None
    except (LogfileError, EstimatesError, OSError) as exc:
        raise failure(exc) from None
    if len(log.posi) == 0:
        raise CommandError('no landmarks to draw against', args.log)
    tracks, wifi, errors = {}, None, None
    if args.model:
        try:
            loc = Localizer.from_model(Model.load(args.model))
        except BundleError as exc:
            raise failure(exc) from None
        frame = loc.frame
        res = run_batch(loc, log.without_landmarks())
        tracks, wifi = stage_tracks(res)
        tracks.pop('wifi', None)
        if len(log.posi) > 1:
            errors = {k: float(np.percentile(v, 75))
                      for k, v in stage_errors(res, log, frame).items()}
    else:
        frame = frame_for_logs([log])
    if est is not None:
        x, y = frame.to_enu(est.lat, est.lon)
        tracks['projected'] = Track(est.t, np.column_stack([x, y]), np.asarray(est.floor, int))
    lm = landmarks_of(log, frame)
    out = plot_trajectory(args.out, args.log.stem, Track(lm.t, lm.xy, lm.floor), tracks, wifi,
                          errors)
    print(f'wrote {out}')
    return 0
