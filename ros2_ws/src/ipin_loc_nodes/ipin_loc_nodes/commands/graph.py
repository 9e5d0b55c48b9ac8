"""Start the ipin-loc node graph (five processes) and keep it running until Ctrl-C or SIGTERM.

Feed it with `ipin-loc play FILE.mcap` (or a live phone) in the same ROS_DOMAIN_ID; read
/projected_pose. Every output line is prefixed with the node's name. A node that dies ends the
graph with a non-zero status.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from ipin_loc_msgs_py import qos

from ipin_loc_nodes.runtime.process_graph import ProcessGraph


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL_DIR',
                        help='trained model directory (ipin-loc train)')
    parser.add_argument('--params', metavar='FILE',
                        help='ROS parameter YAML for the nodes (sections by node name, or /**)')
    parser.add_argument('--namespace', metavar='NS', help='push every node into this namespace')
    parser.add_argument('--qos', choices=qos.MODES, default=qos.LIVE,
                        help="'live' (default: BEST_EFFORT sensor subscriptions that real drivers "
                        "match, VOLATILE /initialpose for RViz, KEEP_LAST outputs) or 'replay' "
                        '(RELIABLE + KEEP_ALL, lossless: for `ipin-loc play` at full speed)')


def run(args: argparse.Namespace) -> int:
    for path, what in ((Path(args.model) / 'manifest.json', 'model manifest'),
                       (Path(args.params) if args.params else None, 'parameter file')):
        if path is not None and not path.is_file():
            print(f'ipin-loc graph: {what} not found: {path}', file=sys.stderr)
            return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    graph = ProcessGraph(args.model, args.params, args.namespace, qos_mode=args.qos)
    status = 0
    try:
        graph.start()
        print(f'ipin-loc graph: started {", ".join(graph.nodes)}; Ctrl-C to stop', flush=True)
        while not stop.wait(0.2):
            dead = graph.dead()
            if dead:
                names = ', '.join(f'{n} (exit {rc})' for n, rc in dead.items())
                print(f'ipin-loc graph: node died: {names}; stopping', file=sys.stderr)
                status = 1
                break
    except KeyboardInterrupt:
        pass
    finally:
        codes = graph.stop()
    print(f'ipin-loc graph: stopped ({", ".join(f"{n} {rc}" for n, rc in codes.items())})')
    return status
