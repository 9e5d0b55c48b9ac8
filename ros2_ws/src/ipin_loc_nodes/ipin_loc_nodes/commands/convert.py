"""Convert GetSensorData logfiles to rosbag2-style MCAP (LOG.txt OUT.mcap, or LOGDIR OUTDIR).

Topics /imu, /magnetic_field, /pressure, /wifi, /initialpose (first landmark) and /ground_truth
(all landmarks). The poses are in a local frame whose datum you choose, because a graph reads
/initialpose in its model's frame:
  --model MODEL_DIR   the model's frame: for anything that will meet a model (a graph, play);
                      a log whose first landmark lies farther than the model's
                      max_start_distance_m from every training position is refused
  --datum LAT,LON     a frame of your own
  --log-frame         the log's own first landmark as the datum: to look at a log alone
The datum used is stored in the MCAP metadata record "ipin_loc".
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ipin_loc_nodes.bag.converter import (
    ConvertError,
    convert,
    convert_folder,
    datum_from_model,
    parse_datum,
)
from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.core.fusion.filter import check_start_in_model_area
from ipin_loc_nodes.data.getsensordata import LogfileError, parse_logfile
from ipin_loc_nodes.data.landmarks import first_landmark_pose
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('source', help='GetSensorData logfile (.txt) or a folder of them')
    parser.add_argument('output', help='output .mcap (or folder: one .mcap per .txt)')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--model', metavar='MODEL_DIR',
                       help="the model's frame (MODEL_DIR/manifest.json, key \"frame\"): what a "
                       'graph with this model expects; refuses a log of another building')
    group.add_argument('--datum', metavar='LAT,LON', help='this datum, in degrees')
    group.add_argument('--log-frame', action='store_true',
                       help="the log's own first landmark as the datum (a log alone; a graph "
                       "would read its /initialpose in the model's frame, off by the shift)")


def run(args: argparse.Namespace) -> int:
    if not (args.model or args.datum or args.log_frame):
        raise UsageError('say which frame the poses are in: --model MODEL_DIR (for a graph), '
                         '--datum LAT,LON or --log-frame')
    src = Path(args.source)
    if not src.exists():
        raise CommandError('no such logfile or folder', src)
    if src.is_file() and Path(args.output).is_dir():
        raise UsageError('the output is a folder; give the output .mcap file', args.output)
    try:
        if args.datum:
            datum, source = parse_datum(args.datum), '--datum'
        elif args.model:
            datum, source = datum_from_model(args.model), f'model {args.model}'
            model = Model.load(args.model)
            for log in sorted(src.glob('*.txt')) if src.is_dir() else [src]:
                _check_in_model_area(log, model)
        else:
            datum, source = None, ''
        stats = (convert_folder(src, args.output, datum, source) if src.is_dir()
                 else [convert(src, args.output, datum, source)])
    except ConvertError as exc:
        raise failure(exc, usage=str(exc).startswith('--datum')) from None
    except (LogfileError, BundleError, OSError, ValueError) as exc:
        raise failure(exc) from None
    for s in stats:
        print(s.summary())
    return 0


def _check_in_model_area(log_path: Path, model: Model) -> None:
    """The check `ipin-loc run` and kalman_fusion make: the first landmark must lie where the
    model was trained (a log of another building would start far off without a word)."""
    log = parse_logfile(log_path)
    if not len(log.posi):
        return  # no landmark, no pose topics: nothing to be in the wrong frame
    _, x0, y0, _ = first_landmark_pose(log, model.frame)
    try:
        check_start_in_model_area(model.path_projector(), x0, y0, model.fusion)
    except ValueError as exc:
        raise CommandError(str(exc), log_path) from None
