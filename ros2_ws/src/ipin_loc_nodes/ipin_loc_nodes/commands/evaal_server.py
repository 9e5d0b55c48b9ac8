"""Serve GetSensorData logs as EvaalAPI trials on this machine (a test server).

Each LOG.txt becomes two trials: LOG (online, slowdown --V, slack --S) and LOG_offline: its
lines from the first landmark on, POSI lines removed, the first landmark as the initial
position. Base URL http://HOST:PORT/evaalapi/. Trials are reloadable (GET TRIAL/reload)
unless --scoring. Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ipin_loc_nodes.commands.errors import CommandError, UsageError, failure
from ipin_loc_nodes.evaal.server import EvaalServer, trials_from_folder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('logs', nargs='+', type=Path, metavar='LOG.txt|DIR',
                        help='logfiles, or folders of them')
    parser.add_argument('--host', default='127.0.0.1', help='address to listen on')
    parser.add_argument('--port', type=int, default=5000, help='TCP port (0: any free one)')
    parser.add_argument('--V', type=float, default=3.0,
                        help='slowdown factor: online trials allow V times real time')
    parser.add_argument('--S', type=float, default=15.0, help='slack of online trials (s)')
    parser.add_argument('--scoring', action='store_true',
                        help='scoring trials: not reloadable, 423 when asked too fast')


def run(args: argparse.Namespace) -> int:
    if not args.V >= 0 or not args.S >= 0:
        raise UsageError(f'--V and --S must be >= 0, got {args.V:g} and {args.S:g}')
    logs = []
    for path in args.logs:
        if not path.exists():
            raise CommandError('no such logfile or folder', path)
        found = sorted(path.glob('*.txt')) if path.is_dir() else [path]
        if not found:
            raise CommandError('no .txt logfile in folder', path)
        logs += found
    try:
        trials = trials_from_folder(logs, V=args.V, S=args.S, reloadable=not args.scoring)
        server = EvaalServer(trials, args.host, args.port)
    except (OSError, ValueError) as exc:
        raise failure(exc) from None
    print(f'serving {len(trials)} trials at {server.base_url} (Ctrl-C stops)', flush=True)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
