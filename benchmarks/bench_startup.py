#!/usr/bin/env python3
"""Graph start-up: from the command to the graph being ready for the first message.

`ipin-loc graph --model M --qos replay` (five processes) and `... --single-process` are started
as a user starts them; a probe in this process subscribes to /projected_pose and /diagnostics
and says the graph is ready once every node's output has its subscriber (each node's
'matched <output>' on /diagnostics: what `ipin-loc run` waits for before it plays). Also each
node alone (`python -m ipin_loc_nodes.<node>`, the time to its 'ready' line) and the import of
its module alone (`python -c 'import ipin_loc_nodes.<node>'`): where the time goes. Several
checkouts (--repo, each with its own .venv) are measured in turn, `--repeat` times, so their
ratio comes from one run on one machine load; the median of the repeats is reported.

    benchmarks/bench_startup.py --model M [--repo PATH[:MODEL] ...] [--repeat 3] [--nodes]

(a checkout's own MODEL: a bundle of its format, e.g. one written before the deep PDR's .npz
for a checkout that reads only that)
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NODES = ('imu_windower', 'deep_pdr', 'wifi_locator', 'kalman_fusion', 'projection')
READY_TIMEOUT_S = 120.0


class ReadinessProbe:
    """Subscribes to every namespace's /projected_pose and to /diagnostics on this process's
    ROS domain; `ready(namespaces)`: every node's output matched."""

    def __init__(self, namespaces: tuple[str, ...] = ('',)) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped

        from ipin_loc_msgs_py import qos, topics

        from ipin_loc_nodes.node_common import OwnedContext, spin_in_thread
        from ipin_loc_nodes.runtime.readiness import GraphStatus

        self._context = OwnedContext()
        self.node = rclpy.create_node('startup_probe', context=self._context.context)
        self.status = {ns: GraphStatus(ns) for ns in namespaces}
        for ns in namespaces:
            prefix = f'/{ns}' if ns else ''
            self.node.create_subscription(PoseWithCovarianceStamped,
                                          prefix + topics.PROJECTED_POSE, lambda _m: None,
                                          qos.STREAM)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                      qos.DIAGNOSTICS)
        self.need = {node: (topic, 1) for node, topic in topics.NODE_OUTPUT.items()}
        self.executor = spin_in_thread(self._context.context, [self.node])

    def _on_diag(self, msg) -> None:
        for status in self.status.values():
            status.on_diagnostics(msg)

    def ready(self) -> bool:
        return not any(s.not_ready(self.need) for s in self.status.values())

    def reset(self) -> None:
        for ns in self.status:
            self.status[ns] = type(self.status[ns])(ns)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._context.close()


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float('nan')


def graph_startup(repo: Path, model: Path, probe: ReadinessProbe, single: bool,
                  env: dict[str, str]) -> tuple[float, float]:
    """(s from the command to ready as the probe sees it, s to the last node's 'ready'
    line) of one `ipin-loc graph` start; then the graph is stopped."""
    probe.reset()
    cmd = [str(repo / '.venv' / 'bin' / 'ipin-loc'), 'graph', '--model', str(model),
           '--qos', 'replay', *(['--single-process'] if single else [])]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    last_ready = [float('nan')]
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.rstrip().endswith(': ready'):
                last_ready[0] = time.monotonic() - t0

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        while not probe.ready():
            if proc.poll() is not None or time.monotonic() - t0 > READY_TIMEOUT_S:
                raise RuntimeError(f'graph not ready (exit {proc.poll()}): '
                                   f'{"".join(lines[-5:])}')
            time.sleep(0.005)
        ready = time.monotonic() - t0
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        reader.join(timeout=5)
    return ready, last_ready[0]


def node_alone(repo: Path, model: Path, node: str, env: dict[str, str]) -> float:
    """s from `python -m ipin_loc_nodes.<node>` to its 'ready' line."""
    cmd = [str(repo / '.venv' / 'bin' / 'python'), '-m', f'ipin_loc_nodes.{node}', '--ros-args',
           '-p', f'model_dir:={model}', '-p', 'qos:=replay']
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        for line in proc.stdout:
            if line.rstrip().endswith(': ready'):
                return time.monotonic() - t0
        raise RuntimeError(f'{node} exited ({proc.wait()}) before it was ready')
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


def import_alone(repo: Path, node: str, env: dict[str, str]) -> float:
    """s of `python -c 'import ipin_loc_nodes.<node>'` (interpreter start included)."""
    t0 = time.monotonic()
    subprocess.run([str(repo / '.venv' / 'bin' / 'python'), '-c',
                    f'import ipin_loc_nodes.{node}'], env=env, check=True)
    return time.monotonic() - t0


def measure(repos: list[Path], model: Path, repeat: int, nodes: bool,
            say=lambda _m: None, models: dict[Path, Path] | None = None
            ) -> dict[Path, dict[str, float]]:
    """Median seconds per repo: 'five processes', 'single process' (probe-ready), their
    'last ready line', and with `nodes` 'alone <node>' / 'import <node>'; `models`: a repo's
    own bundle instead of `model`."""
    models = models or {}
    from ipin_loc_nodes.runtime.dds_profile import use_profile
    from ipin_loc_nodes.runtime.domain_lease import lease_domain

    samples: dict[Path, dict[str, list[float]]] = {r: {} for r in repos}
    with lease_domain() as lease:
        env = use_profile({**os.environ, 'ROS_DOMAIN_ID': str(lease.id),
                           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # each command starts as a user's
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        probe = ReadinessProbe()
        try:
            for i in range(repeat):
                for repo in repos:  # interleaved: the same machine load for each
                    got = samples[repo]
                    model_of = models.get(repo, model)
                    for single, name in ((False, 'five processes'), (True, 'single process')):
                        ready, line = graph_startup(repo, model_of, probe, single, env)
                        got.setdefault(name, []).append(ready)
                        got.setdefault(f'{name}, last ready line', []).append(line)
                        say(f'{repo.name} #{i + 1} {name}: ready {ready:.2f} s')
                    if nodes:
                        for node in NODES:
                            got.setdefault(f'alone {node}', []).append(
                                node_alone(repo, model_of, node, env))
                            got.setdefault(f'import {node}', []).append(
                                import_alone(repo, node, env))
        finally:
            probe.close()
    return {r: {k: _median(v) for k, v in s.items()} for r, s in samples.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path, required=True)
    parser.add_argument('--repo', action='append',
                        help='checkout with its .venv, PATH or PATH:MODEL (repeat; default: '
                        'this one)')
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--nodes', action='store_true', help='also each node alone')
    args = parser.parse_args()
    repos, models = [], {}
    for item in args.repo or [str(REPO)]:
        path, _, own = item.partition(':')
        repos.append(Path(path).resolve())
        if own:
            models[repos[-1]] = Path(own).resolve()
    result = measure(repos, args.model.resolve(), args.repeat, args.nodes,
                     lambda m: print(f'[startup] {m}', file=sys.stderr, flush=True), models)
    keys = list(next(iter(result.values())))
    print(f'| seconds (median of {args.repeat}) | ' + ' | '.join(str(r) for r in repos) + ' |')
    print('| --- |' + ' ---: |' * len(repos))
    for key in keys:
        print(f'| {key} | ' + ' | '.join(f'{result[r][key]:.2f}' for r in repos) + ' |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
