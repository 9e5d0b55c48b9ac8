"""Serve GetSensorData logs as EvaalAPI trials on this machine (a test server).

Each LOG.txt becomes two trials: LOG (online, slowdown --V, slack --S) and LOG_offline: its
lines from the first landmark on, POSI lines removed, the first landmark as the initial
position. Base URL http://HOST:PORT/evaalapi/. Trials are reloadable (GET TRIAL/reload)
unless --scoring. Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ipin_loc_nodes.evaal.server import EvaalServer, trials_from_folder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('logs', nargs='+', type=Path, metavar='LOG.txt|DIR',
                        help='logfiles, or folders of them')
    parser.add_argument('--host', default='127.0.0.1')
    parser.add_argument('--port', type=int, default=5000)
    parser.add_argument('--V', type=float, default=3.0, help='slowdown factor (default 3)')
    parser.add_argument('--S', type=float, default=15.0, help='slack, seconds (default 15)')
    parser.add_argument('--scoring', action='store_true',
                        help='scoring trials: not reloadable, 423 when asked too fast')


def run(args: argparse.Namespace) -> int:
    logs = []
    for path in args.logs:
        logs += sorted(path.glob('*.txt')) if path.is_dir() else [path]
    if not logs:  # a folder without logs: nothing to serve, forever
        print(f'ipin-loc evaal-server: no .txt logfile in {", ".join(map(str, args.logs))}',
              file=sys.stderr)
        return 1
    try:
        trials = trials_from_folder(logs, V=args.V, S=args.S, reloadable=not args.scoring)
        server = EvaalServer(trials, args.host, args.port)
    except (OSError, ValueError) as exc:
        print(f'ipin-loc evaal-server: {exc}', file=sys.stderr)
        return 1
    print(f'serving {len(trials)} trials at {server.base_url} (Ctrl-C stops)', flush=True)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
