#!/usr/bin/env python3
"""`make bench`: speed of the whole system, written to benchmarks/RESULTS.md (table last).

1. Graph real-time factor at --max on the largest log, zero loss checked against `run --batch`
   (every row equal), and where the time goes: CPU seconds of each node process (psutil).
2. End-to-end latency at --rate 1: wall time from the player's last IMU sample that a window
   needs (the first sample at or after the window end, seen by a subscriber in this process)
   to the /projected_pose that the window completes; p50 and p99.
3. CPU (% of one core) and peak resident memory of each node at --rate 1.
4. Training time on every log, conversion time and batch `run` time per log.
Uses the real IPIN 2023 logs when present, else simulated ones.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
NODES = ('imu_windower', 'deep_pdr', 'wifi_locator', 'kalman_fusion', 'projection')
sys.path.insert(0, str(REPO / 'benchmarks'))
from bench_io import machine  # noqa: E402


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
                    name = next((n for n in NODES if f'ipin_loc_nodes.{n}' in cmd), None)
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
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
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


class LatencyProbe:
    """Subscribes /imu and /projected_pose on the graph's domain and times both arrivals."""

    def __init__(self, domain: int) -> None:
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Imu

        from ipin_loc_msgs_py import qos, topics
        from ipin_loc_msgs_py.local_frame import stamp_to_seconds

        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('latency_probe', context=self.context)
        self.imu: list[tuple[float, float]] = []
        self.out: list[tuple[float, float]] = []

        def stamp(m):
            return stamp_to_seconds(m.header.stamp.sec, m.header.stamp.nanosec)

        self.node.create_subscription(Imu, topics.IMU, lambda m: self.imu.append(
            (stamp(m), time.monotonic())), qos.STREAM)
        self.node.create_subscription(PoseWithCovarianceStamped, topics.PROJECTED_POSE,
                                      lambda m: self.out.append((stamp(m), time.monotonic())),
                                      qos.STREAM)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # shutdown
            pass

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def latencies_ms(self, stride_s: float) -> np.ndarray:
        imu_t = np.array([s for s, _ in self.imu])
        imu_w = np.array([w for _, w in self.imu])
        order = np.argsort(imu_t, kind='stable')
        imu_t, imu_w = imu_t[order], imu_w[order]
        lat = []
        for g, wall in self.out:
            window_end = np.ceil(g / stride_s - 1e-9) * stride_s
            i = np.searchsorted(imu_t, window_end - 1e-9)
            if i < len(imu_t):
                lat.append((wall - imu_w[i]) * 1e3)
        return np.array(lat)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of logs')
    parser.add_argument('--model', type=Path, help='use this bundle instead of training one')
    parser.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'RESULTS.md')
    parser.add_argument('--latency-log', type=Path,
                        help='log for the --rate 1 runs (default: the shortest one)')
    args = parser.parse_args()

    from ipin_loc_nodes.core.estimates import read_est_csv
    from ipin_loc_nodes.core.getsensordata import parse_logfile
    from ipin_loc_nodes.core.model_bundle import load_bundle
    from ipin_loc_nodes.core.pipeline import Localizer, run_batch
    from ipin_loc_nodes.core.training import TrainConfig, find_logs, load_logs, train_bundle
    from ipin_loc_nodes.logfile_to_mcap import convert

    tmp = Path(tempfile.mkdtemp(prefix='ipin-bench-'))
    logs = find_logs([args.data]) if args.data.is_dir() else []
    source = f'real logs in {args.data}'
    if not logs:
        from ipin_loc_nodes.core.simulator import simulate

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

    bundle = load_bundle(model)
    loc = Localizer.from_bundle(bundle)
    conv, batch = [], []
    for p in logs:
        t = time.perf_counter()
        convert(p, tmp / 'bag.mcap', datum=bundle.frame)
        conv.append(time.perf_counter() - t)
        log = parse_logfile(p)
        t = time.perf_counter()
        run_batch(loc, log.without_landmarks())
        batch.append(time.perf_counter() - t)
    rows.append(('conversion time per log (logfile -> MCAP)',
                 f'mean {np.mean(conv):.2f} s, max {np.max(conv):.2f} s', '-',
                 f'`convert()` on each of {len(logs)} logs, parse included'))
    rows.append(('batch `run` time per log', f'mean {np.mean(batch):.2f} s, max '
                 f'{np.max(batch):.2f} s', '-', f'`run_batch` on each of {len(logs)} logs'))

    largest = max(logs, key=lambda p: p.stat().st_size)
    log = parse_logfile(largest)
    say(f'graph at --max on {largest.name} ({log.duration:.0f} s of log)')
    domain = random.Random(os.getpid()).randint(1, 100)
    wall, mon, summary = run_graph(model, largest, tmp / 'max.csv', ['--max'], domain)
    est = read_est_csv(tmp / 'max.csv')
    ref = run_batch(loc, log.without_landmarks()).estimates
    same = len(est) == len(ref) and bool(np.all(np.hypot(est.x - ref.x, est.y - ref.y) < 1e-6))
    t0 = float(log.posi[0, 0])
    play_span = log.t_end - min(log.t_start, t0)
    rtf = play_span / wall
    cpu = ', '.join(f'{n} {mon.cpu.get(n, 0):.1f}' for n in NODES)
    rows.append(('graph real-time factor at --max', f'{rtf:.1f}x ({play_span:.0f} s of log in '
                 f'{wall:.1f} s wall, start-up included)', '>= 30x',
                 f'`ipin-loc run --max` on {largest.name}; rows == batch: {same} '
                 f'({len(est)} rows, zero loss)'))
    import re

    found = re.search(r'real-time factor ([0-9.]+); player ([0-9.]+) s, graph start-up '
                      r'([0-9.]+) s', summary)
    if found:
        rows.append(('graph real-time factor at --max, after start-up',
                     f'{float(found[1]):.1f}x (player {found[2]} s; start-up {found[3]} s '
                     'not counted)', '>= 30x', 'the summary line of `ipin-loc run --max`'))
    rows.append(('where the time goes at --max (CPU s per node)', cpu, '-',
                 'psutil user+system time of each node process, whole run'))

    lat_log = args.latency_log or min(logs, key=lambda p: parse_logfile(p).duration)
    llog = parse_logfile(lat_log)
    say(f'graph at --rate 1 on {lat_log.name} ({llog.duration:.0f} s of log, real time)')
    domain2 = domain % 100 + 1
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
    lat = probe.latencies_ms(float(bundle.manifest['window']['stride_s']))
    probe.close()
    rows.append(('end-to-end latency at --rate 1', f'p50 {np.percentile(lat, 50):.1f} ms, p99 '
                 f'{np.percentile(lat, 99):.1f} ms (n = {len(lat)})', 'p99 < 20 ms',
                 'last IMU sample a window needs -> its /projected_pose, both seen by one '
                 'subscriber process'))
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

    table = ['| metric | value | target | how measured |', '| --- | --- | --- | --- |']
    table += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    head = (f'# ipin-loc benchmarks\n\nMachine: {machine()}. Date: '
            f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}. Data: {source}. '
            f'Command: `make bench` (`python benchmarks/run_benchmarks.py`).\n\n')
    text = head + '\n'.join(table) + '\n'
    args.out.write_text(text)
    (args.out.with_suffix('.json')).write_text(json.dumps(
        {'rows': rows, 'machine': machine(), 'source': source}, indent=2) + '\n')
    print()
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
