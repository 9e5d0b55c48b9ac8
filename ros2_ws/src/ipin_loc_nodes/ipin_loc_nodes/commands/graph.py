"""Start the ipin-loc node graph (five processes) and keep it running until Ctrl-C or SIGTERM.

Feed it with `ipin-loc play FILE.mcap` (or your own sensor drivers) in the same ROS_DOMAIN_ID;
read /projected_pose. Every output line is prefixed with the node's name. Once every node has
started (model loaded, subscriptions made) it prints 'ipin-loc graph: ready'. A node that dies
ends the graph with exit status 1.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
from pathlib import Path

from ipin_loc_msgs_py import qos
from ipin_loc_msgs_py.topics import NODES

from ipin_loc_nodes.commands.errors import CommandError
from ipin_loc_nodes.commands.options import domain_id as check_domain_id
from ipin_loc_nodes.runtime.dds_profile import use_profile
from ipin_loc_nodes.runtime.process_graph import ProcessGraph


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--model', required=True, metavar='MODEL_DIR',
                        help='trained model directory (ipin-loc train)')
    parser.add_argument('--params', metavar='FILE',
                        help='ROS parameter YAML for the nodes (sections by node name, or /**)')
    parser.add_argument('--namespace', metavar='NS', help='push every node into this namespace')
    parser.add_argument('--qos', choices=qos.MODES, default=qos.LIVE,
                        help="'live': BEST_EFFORT sensor subscriptions that real drivers "
                        "match, VOLATILE /initialpose for RViz, KEEP_LAST outputs; 'replay': "
                        'RELIABLE + KEEP_ALL, lossless, for `ipin-loc play` at any speed')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help="ROS_DOMAIN_ID of the nodes (default: the environment's)")
    parser.add_argument('--single-process', action='store_true',
                        help='all five nodes in one process on one executor (like a component '
                        'container): same topics, output and diagnostics, a third of the memory')


def ready_count(graph: ProcessGraph) -> int:
    """Nodes that have logged 'ready' (node_common.run_node; the container logs it per node)."""
    return sum(line.endswith(': ready') for proc in graph.nodes.values() for line in proc.lines)


def run(args: argparse.Namespace) -> int:
    check_domain_id(args.domain_id)
    for path, what in ((Path(args.model) / 'manifest.json', 'model manifest not found'),
                       (Path(args.params) if args.params else None, 'parameter file not found')):
        if path is not None and not path.is_file():
            raise CommandError(what, path)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    env = dict(os.environ)
    if args.domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(args.domain_id)
    use_profile(env)
    graph = ProcessGraph(args.model, args.params, args.namespace, env=env, qos_mode=args.qos,
                         single_process=args.single_process)
    died, ready = '', False
    try:
        graph.start()
        print(f'ipin-loc graph: started {", ".join(graph.nodes)}; Ctrl-C to stop', flush=True)
        while not stop.wait(0.2):
            dead = graph.dead()
            if dead:
                died = ', '.join(f'{n} (exit {rc})' for n, rc in dead.items())
                break
            if not ready and ready_count(graph) >= len(NODES):
                ready = True
                print(f'ipin-loc graph: ready (qos {args.qos}, ROS_DOMAIN_ID '
                      f'{graph.env.get("ROS_DOMAIN_ID", "0")})', flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        codes = graph.stop()
    print(f'ipin-loc graph: stopped ({", ".join(f"{n} {rc}" for n, rc in codes.items())})')
    if died:
        raise CommandError('a node died, the graph stopped', died)
    return 0
