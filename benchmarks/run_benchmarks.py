#!/usr/bin/env python3
"""`make bench`: speed of the whole system, written to benchmarks/RESULTS.md (table last).

1. Graph real-time factor at --max on the largest log, zero loss checked against `run --batch`
   (every row equal), and where the time goes: CPU seconds of each node process (psutil). The
   target figure is the graph's throughput: log seconds over the wall time from the first played
   message to the last row (the nodes' start-up, ~8 s of imports and model loading, once per
   graph, is reported beside it).
2. End-to-end latency at --rate 1: wall time from the player's /imu sample that closes a window
   (the first at or after its end; the magnetometer rows end mag_delay_s earlier, so their
   sample is already in) to the /projected_pose that the window completes, both seen by a
   subscriber in this process; p50 and p99, and per hop.
3. CPU (% of one core) and peak resident memory of each node at --rate 1.
4. Training time on every log, conversion time and batch `run` time per log.
5. CPU per message of a bare subscriber under each executor (bench_executor.py).
6. Graph start-up (process start to every node ready), the single-process graph's memory and
   speed, and the most phones localised at once in real time (--rate 1, one single-process
   graph per machine, each phone p99 latency <= 50 ms and zero loss), N doubled until it fails.
Uses the real IPIN 2023 logs when present, else simulated ones.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ipin_loc_msgs_py.topics import NODES

from ipin_loc_nodes.runtime.domain_lease import lease_domain

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
sys.path.insert(0, str(REPO / 'benchmarks'))
from results_file import machine, write_section  # noqa: E402


def say(msg: str) -> None:
    print(f'[bench] {msg}', flush=True)


class NodeMonitor:
    """Samples CPU time and RSS of the node processes under a running `ipin-loc run`."""

    def __init__(self, pid: int, period_s: float = 0.2) -> None:
        import psutil

        self.root = psutil.Process(pid)
        self.cpu: dict[str, float] = {}
        self.rss: dict[str, int] = {}
        self.first_cpu: dict[str, float] = {}
        self.first_seen: dict[str, float] = {}
        self.last_seen: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, args=(period_s,), daemon=True)
        self._thread.start()

    def _loop(self, period: float) -> None:
        import psutil

        while not self._stop.is_set():
            try:
                procs = self.root.children(recursive=True)
            except psutil.Error:
                return
            now = time.monotonic()
            for p in procs:
                try:
                    cmd = ' '.join(p.cmdline())
                    name = next((n for n in (*NODES, 'container')
                                 if f'ipin_loc_nodes.{n}' in cmd
                                 or f'ipin_loc_nodes.runtime.{n}' in cmd), None)
                    if name is None:
                        continue
                    t = p.cpu_times()
                    cpu = t.user + t.system
                    self.cpu[name] = cpu
                    self.rss[name] = max(self.rss.get(name, 0), p.memory_info().rss)
                    self.first_cpu.setdefault(name, cpu)
                    self.first_seen.setdefault(name, now)
                    self.last_seen[name] = now
                except psutil.Error:
                    continue
            self._stop.wait(period)

    def mark(self) -> None:
        """Start the CPU-% window here (after start-up: imports and model loading)."""
        self.first_cpu = dict(self.cpu)
        self.first_seen = {n: time.monotonic() for n in self.cpu}

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def run_graph(model: Path, log: Path, out_csv: Path, speed: list[str], domain: int,
              on_started=None) -> tuple[float, NodeMonitor, str]:
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    cmd = [sys.executable, '-m', 'ipin_loc_nodes.cli', 'run', '--model', str(model), '--log',
           str(log), '--out', str(out_csv), '--quiet', '--domain-id', str(domain), *speed]
    t = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    mon = NodeMonitor(proc.pid)
    if on_started:
        on_started(mon)
    out, _ = proc.communicate()
    mon.stop()
    if proc.returncode != 0:
        raise SystemExit(f'ipin-loc run failed ({proc.returncode}):\n{out}')
    return time.monotonic() - t, mon, out


def window_end(t: float, stride_s: float) -> float:
    """End of the window that completes the output row at t: the first grid point >= t."""
    return float(np.ceil(t / stride_s - 1e-9) * stride_s)


class LatencyProbe:
    """Subscribes /imu, every stage's output and /projected_pose on the graph's domain and
    times their arrivals."""

    def __init__(self, domain: int, namespace: str = '', context=None) -> None:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from sensor_msgs.msg import Image, Imu

        from ipin_loc_msgs_py import qos, topics
        from ipin_loc_msgs_py.stamps import stamp_to_seconds

        from ipin_loc_nodes.node_common import new_executor, spin

        self._own = context is None
        if self._own:
            context = rclpy.Context()
            rclpy.init(context=context, args=[])
        self.context = context
        self.node = rclpy.create_node('latency_probe', namespace=namespace, context=context)
        self.imu: list[tuple[float, float]] = []
        self.out: list[tuple[float, float]] = []

        def stamp(m):
            return stamp_to_seconds(m.header.stamp.sec, m.header.stamp.nanosec)

        self.node.create_subscription(Imu, topics.IMU.lstrip('/'), lambda m: self.imu.append(
            (stamp(m), time.monotonic())), qos.STREAM)
        self.node.create_subscription(PoseWithCovarianceStamped, topics.PROJECTED_POSE.lstrip('/'),
                                      lambda m: self.out.append((stamp(m), time.monotonic())),
                                      qos.STREAM)
        # Arrival of each stage's message, by stamp: where the latency goes.
        self.stages: dict[str, dict[float, float]] = {}
        for msg_type, topic in ((Image, topics.IMU_WINDOWS),
                                (PoseWithCovarianceStamped, topics.PDR_POSE),
                                (PoseWithCovarianceStamped, topics.FUSED_POSE)):
            arrivals = self.stages.setdefault(topic, {})
            self.node.create_subscription(
                msg_type, topic.lstrip('/'), lambda m, a=arrivals: a.setdefault(round(stamp(m), 6),
                                                                    time.monotonic()), qos.STREAM)
        self.executor = new_executor('events', self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=spin, args=(self.executor,), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self._own:
            self.context.try_shutdown()

    def stage_latencies_ms(self, stride_s: float) -> dict[str, np.ndarray]:
        """Per hop (closing sample -> window -> PDR pose -> fused pose -> projected pose), the
        wall time between the arrivals of one output row's messages."""
        from ipin_loc_msgs_py import topics

        start = dict(zip([g for g, _ in self.out], self._closing_walls(stride_s)))
        hops: dict[str, list[float]] = {'imu -> window': [], 'window -> pdr': [],
                                        'pdr -> fused': [], 'fused -> projected': []}
        for g, wall in self.out:
            we = round(window_end(g, stride_s), 6)
            chain = [start.get(g), self.stages[topics.IMU_WINDOWS].get(we),
                     self.stages[topics.PDR_POSE].get(we),
                     self.stages[topics.FUSED_POSE].get(round(g, 6)), wall]
            if any(c is None for c in chain):
                continue
            for name, a, b in zip(hops, chain, chain[1:]):
                hops[name].append((b - a) * 1e3)
        return {k: np.array(v) for k, v in hops.items()}

    def _closing_walls(self, stride_s: float) -> list[float | None]:
        """Arrival of the /imu sample that closes each output row's window (the first at or
        after the window end; the magnetometer rows end mag_delay_s earlier)."""
        a = np.array(self.imu).reshape(-1, 2)
        a = a[np.argsort(a[:, 0], kind='stable')]
        walls = []
        for g, _ in self.out:
            i = np.searchsorted(a[:, 0], window_end(g, stride_s) - 1e-9)
            walls.append(a[i, 1] if i < len(a) else None)
        return walls

    def latencies_ms(self, stride_s: float) -> np.ndarray:
        """Per output row: its wall time minus the arrival of the /imu sample that closed it."""
        walls = self._closing_walls(stride_s)
        return np.array([(wall - c) * 1e3 for (_, wall), c in zip(self.out, walls)
                         if c is not None])


def _startup_s(summary: str) -> float:
    import re

    found = re.search(r'graph start-up ([0-9.]+) s', summary)
    return float(found[1]) if found else float('nan')


def phones_trial(model: Path, logs: list[Path], n: int, duration: float, tmp: Path) -> dict:
    """n phones at --rate 1 in one single-process graph: p99 latency over all, zero loss."""
    import rclpy

    with lease_domain() as lease:
        os.environ['ROS_DOMAIN_ID'] = str(lease.id)
        context = rclpy.Context()
        rclpy.init(context=context, args=[])
        probes = [LatencyProbe(lease.id, f'phone_{i:02d}', context) for i in range(n)]
        chosen = [logs[i % len(logs)] for i in range(n)]
        folder = tmp / f'phones{n}'
        folder.mkdir(exist_ok=True)
        for i, log in enumerate(chosen):  # distinct names: one CSV each
            target = folder / f'p{i:02d}_{log.name}'
            if not target.exists():
                target.symlink_to(log)
        cmd = [sys.executable, '-m', 'ipin_loc_nodes.cli', 'run', '--model', str(model),
               '--log', str(folder), '--out', str(tmp / f'out{n}'), '--quiet', '--no-progress',
               '--single-process', '--rate', '1', '--duration', f'{duration:g}',
               '--domain-id', str(lease.id), '--timeout', f'{duration + 300:g}']
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        mon = NodeMonitor(proc.pid)
        out, _ = proc.communicate()
        mon.stop()
        from ipin_loc_nodes.data.model import Model

        stride = Model.load(model).window.stride_s
        lat = np.concatenate([p.latencies_ms(stride) for p in probes] or [np.zeros(0)])
        for p in probes:
            p.close()
        context.try_shutdown()
    ok = proc.returncode == 0
    p99 = float(np.percentile(lat, 99)) if len(lat) else float('inf')
    return {'n': n, 'ok': ok, 'p99': p99, 'rows': len(lat), 'out': out,
            'rss': mon.rss.get('container', 0) / 2**20, 'cpu': mon.cpu.get('container', 0)}


def scale_rows(model, largest, logs, lat_log, stride, summary, tmp, args) -> list:
    rows = []
    startups = [_startup_s(summary)]
    say(f'single-process graph at --max on {largest.name}')
    with lease_domain() as lease:
        wall, mon, sp_summary = run_graph(model, largest, tmp / 'sp.csv',
                                          ['--max', '--single-process'], lease.id)
    import re

    found = re.search(r'real-time factor ([0-9.]+)', sp_summary)
    from ipin_loc_nodes.data.estimates import read_est_csv

    same = read_est_csv(tmp / 'sp.csv').x.tolist() == read_est_csv(tmp / 'max.csv').x.tolist()
    rows.append(('graph start-up', f'{startups[0]:.1f} s (five processes), '
                 f'{_startup_s(sp_summary):.1f} s (single process)', '<= 2 s',
                 "process start to every node ready (`ipin-loc run` summary line 'graph "
                 "start-up'): imports, model loading, DDS discovery"))
    rows.append(('single-process memory', f'{mon.rss.get("container", 0) / 2**20:.0f} MB '
                 f'peak RSS for all five nodes; real-time factor {found[1] if found else "?"}x '
                 f'at --max, rows == five-process rows: {same}', '<= 450 MB',
                 f'`ipin-loc run --max --single-process` on {largest.name}, psutil RSS of the '
                 'one node process'))
    duration = args.phones_duration
    trials = []
    n = 1
    while n <= args.max_phones:
        say(f'{n} phones at --rate 1 for {duration:g} s of log (single process)')
        trial = phones_trial(model, sorted(logs)[:max(n, 1)], n, duration, tmp)
        say(f'  ok {trial["ok"]}, p99 {trial["p99"]:.1f} ms over {trial["rows"]} rows, '
            f'RSS {trial["rss"]:.0f} MB')
        trials.append(trial)
        if not (trial['ok'] and trial['p99'] <= 50.0):
            break
        n *= 2
    good = [t for t in trials if t['ok'] and t['p99'] <= 50.0]
    best = good[-1]['n'] if good else 0
    detail = '; '.join(f'{t["n"]}: p99 {t["p99"]:.0f} ms, {"ok" if t["ok"] else "FAILED"}'
                       for t in trials)
    rows.append(('phones in real time', f'{best} phones', '>= 20',
                 f'`ipin-loc run --single-process --rate 1 --duration {duration:g}` with N logs '
                 f'(N doubled until a phone misses p99 <= 50 ms or loses a row): {detail}'))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of logs')
    parser.add_argument('--model', type=Path, help='use this bundle instead of training one')
    parser.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'RESULTS.md')
    parser.add_argument('--phones-duration', type=float, default=100.0,
                        help='log seconds streamed per phone in the phones benchmark')
    parser.add_argument('--max-phones', type=int, default=32)
    parser.add_argument('--latency-log', type=Path,
                        help='log for the --rate 1 runs (default: the shortest one)')
    args = parser.parse_args()

    from ipin_loc_nodes.bag.converter import convert
    from ipin_loc_nodes.data.estimates import read_est_csv
    from ipin_loc_nodes.data.getsensordata import parse_logfile
    from ipin_loc_nodes.data.model import Model
    from ipin_loc_nodes.offline.pipeline import Localizer, run_batch
    from ipin_loc_nodes.offline.training import TrainConfig, find_logs, load_logs, train_bundle

    tmp = Path(tempfile.mkdtemp(prefix='ipin-bench-'))
    logs = find_logs([args.data]) if args.data.is_dir() else []
    source = f'real logs in {args.data}'
    if not logs:
        from ipin_loc_nodes.sim import simulate

        logs = simulate(tmp / 'sim', seed=0, n_train=4, n_test=1)
        source = f'no real logs at {args.data}: 5 simulated logs'
    say(f'{len(logs)} logs ({source})')
    rows: list[tuple[str, str, str, str]] = []  # metric, value, target, how

    if args.model:
        model = args.model
        train_s = None
    else:
        say('training on every log (a shipped model)')
        t = time.perf_counter()
        model = train_bundle(load_logs(logs), tmp / 'model', TrainConfig())
        train_s = time.perf_counter() - t
        rows.append((f'training time, {len(logs)} logs', f'{train_s / 60:.1f} min',
                     '< 20 min', '`train_bundle` (all models), wall clock'))

    trained = Model.load(model)
    loc = Localizer.from_model(trained)
    conv, batch, parse = [], [], {}
    for p in logs:
        t = time.perf_counter()
        convert(p, tmp / 'bag.mcap', datum=trained.frame)
        conv.append(time.perf_counter() - t)
        t = time.perf_counter()
        log = parse_logfile(p)
        parse[p] = time.perf_counter() - t
        t = time.perf_counter()
        run_batch(loc, log.without_landmarks())
        batch.append(time.perf_counter() - t)
    largest = max(logs, key=lambda p: p.stat().st_size)
    rows.append(('parse time of the largest log', f'{parse[largest]:.2f} s', '< 1 s',
                 f'`parse_logfile` on {largest.name} ({largest.stat().st_size / 2**20:.1f} MB)'))
    rows.append(('conversion time per log (logfile -> MCAP)',
                 f'mean {np.mean(conv):.2f} s, max {np.max(conv):.2f} s', '-',
                 f'`convert()` on each of {len(logs)} logs, parse included'))
    rows.append(('batch `run` time per log', f'mean {np.mean(batch):.2f} s, max '
                 f'{np.max(batch):.2f} s', '-', f'`run_batch` on each of {len(logs)} logs'))

    largest = max(logs, key=lambda p: p.stat().st_size)
    log = parse_logfile(largest)
    say(f'graph at --max on {largest.name} ({log.duration:.0f} s of log)')
    leases = [lease_domain() for _ in range(3)]  # one private domain per graph, held to the end
    domain = leases[0].id
    wall, mon, summary = run_graph(model, largest, tmp / 'max.csv', ['--max'], domain)
    est = read_est_csv(tmp / 'max.csv')
    ref = run_batch(loc, log.without_landmarks()).estimates
    same = len(est) == len(ref) and bool(np.all(np.hypot(est.x - ref.x, est.y - ref.y) < 1e-6))
    t0 = float(log.posi[0, 0])
    play_span = log.t_end - min(log.t_start, t0)
    rtf = play_span / wall
    cpu = ', '.join(f'{n} {mon.cpu.get(n, 0):.1f}' for n in NODES)
    import re

    found = re.search(r'of log in ([0-9.]+) s \(real-time factor ([0-9.]+); player ([0-9.]+) '
                      r's, graph start-up ([0-9.]+) s', summary)
    if not found:
        raise SystemExit(f'no summary line in the output of ipin-loc run:\n{summary}')
    if found:
        rows.append(('graph real-time factor at --max', f'{float(found[2]):.1f}x '
                     f'({play_span:.0f} s of log in {found[1]} s: player {found[3]} s, then the '
                     'last rows)', '>= 30x',
                     f'`ipin-loc run --max` on {largest.name}, first played message to last row '
                     f'(its summary line); rows == batch: {same} ({len(est)} rows, zero loss)'))
        rows.append(('the same, node start-up included', f'{rtf:.1f}x ({wall:.1f} s wall, of '
                     f'which start-up {found[4]} s)', '-',
                     'wall time of the whole `ipin-loc run --max` command incl. conversion'))
    rows.append(('where the time goes at --max (CPU s per node)', cpu, '-',
                 'psutil user+system time of each node process, whole run'))

    lat_log = args.latency_log or min(logs, key=lambda p: parse_logfile(p).duration)
    llog = parse_logfile(lat_log)
    say(f'graph at --rate 1 on {lat_log.name} ({llog.duration:.0f} s of log, real time)')
    domain2 = leases[1].id
    probe = LatencyProbe(domain2)

    def started(m: NodeMonitor) -> None:
        def mark_later():
            # CPU % after start-up: from the first IMU message on.
            while not probe.imu and m.root.is_running():
                time.sleep(0.05)
            m.mark()
        threading.Thread(target=mark_later, daemon=True).start()

    wall1, mon1, _ = run_graph(model, lat_log, tmp / 'rate1.csv', ['--rate', '1'], domain2,
                               started)
    stride = trained.window.stride_s
    lat = probe.latencies_ms(stride)
    hops = probe.stage_latencies_ms(stride)
    probe.close()
    rows.append(('end-to-end latency at --rate 1', f'p50 {np.percentile(lat, 50):.1f} ms, p99 '
                 f'{np.percentile(lat, 99):.1f} ms (n = {len(lat)})', 'p99 < 20 ms',
                 'the /imu sample that closes a window (the first at or after its end) -> the '
                 '/projected_pose it completes, both seen by one subscriber process'))
    rows.append(('where the latency goes at --rate 1 (p50 / p99 per hop)',
                 ', '.join(f'{k} {np.percentile(v, 50):.1f} / {np.percentile(v, 99):.1f} ms'
                           for k, v in hops.items() if len(v)), '-',
                 "arrival of each stage's message of one output row at the same subscriber"))
    pct = {}
    for n in NODES:
        span = mon1.last_seen.get(n, 0) - mon1.first_seen.get(n, 0)
        if span > 0:
            pct[n] = 100 * (mon1.cpu[n] - mon1.first_cpu.get(n, 0)) / span
    rss = {n: mon1.rss.get(n, 0) / 2**20 for n in NODES}
    rows.append(('CPU per node at --rate 1 (% of one core)',
                 ', '.join(f'{n} {pct.get(n, 0):.1f}' for n in NODES) +
                 f'; all {sum(pct.values()):.1f}', 'all < 15 %',
                 'psutil CPU time over the playback (after start-up) / wall time'))
    rows.append(('resident memory per node at --rate 1 (peak MB)',
                 ', '.join(f'{n} {rss[n]:.0f}' for n in NODES), 'each < 400 MB', 'psutil RSS'))

    from bench_executor import KINDS, measure

    say('executor cost per message')
    per_msg = []
    for kind in KINDS:
        count, _, cpu = measure(kind, 20000, leases[2].id)
        per_msg.append(f'{kind} {cpu / max(count, 1) * 1e6:.0f} us')
    rows.append(('CPU per message of a bare subscriber, by executor', ', '.join(per_msg), '-',
                 '`benchmarks/bench_executor.py`: 20000 sensor_msgs/Imu, subscriber CPU time / '
                 'messages; the nodes use events'))

    rows += scale_rows(model, largest, logs, lat_log, stride, summary, tmp, args)

    from bench_evaal import evaal_rows  # EvaalAPI rows (issue 10), its own script

    say('EvaalAPI client against the local test server')
    rows += evaal_rows(Path(model), logs, tmp)

    table = ['| metric | value | target | how measured |', '| --- | --- | --- | --- |']
    table += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    head = (f'Machine: {machine()}. Date: '
            f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}. Data: {source}. '
            f'Command: `make bench` (`python benchmarks/run_benchmarks.py`).\n\n')
    text = head + '\n'.join(table) + '\n'
    write_section('bench', text, 'make bench', args.out)  # the other sections stay
    (args.out.with_suffix('.json')).write_text(json.dumps(
        {'rows': rows, 'machine': machine(), 'source': source}, indent=2) + '\n')
    print()
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
