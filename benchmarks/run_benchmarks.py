#!/usr/bin/env python3
"""`make bench`: speed of the whole system, written to benchmarks/RESULTS.md from one run.

Each section is a benchmark that gives rows (metric, value, target, met, how measured); one
that fails or runs past its time budget says so in its rows ('did not finish: ...') instead of
leaving an earlier figure. The sections, in order:
1. Training time on every log (unless --model), parse, conversion and batch `run` time.
2. Graph start-up: from the command to the graph being ready for the first message, five
   processes and one (bench_startup.py), and each node alone.
3. The whole `ipin-loc run --max` on the log nearest 239 s, conversion and start-up included,
   and the CPU seconds of each process.
4. The graph real-time factor at --max on the largest log, every row checked against
   `run --batch` (zero loss).
5. End-to-end latency at --rate 1 (the /imu sample that closes a window -> the /projected_pose
   it completes, both seen by a probe in this process), per hop, CPU and memory per node.
6. CPU per message of a bare subscriber under each executor (bench_executor.py).
7. The single-process graph at --max: memory, speed, rows equal to the five processes'.
8. Phones in real time: N phones at --rate 1 in one single-process graph; the largest N whose
   p99 latency is <= 50 ms and that loses nothing, with CPU and memory per phone.
9. The EvaalAPI client against the local test server (bench_evaal.py).
10. `parse memory` (benchmarks/bench_parse_memory.py, when present).
Uses the real IPIN 2023 logs when present, else simulated ones. About 12 minutes on the
2-core machine when it is otherwise idle.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ipin_loc_msgs_py.topics import NODES

from ipin_loc_nodes.runtime.domain_lease import lease_domain

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data' / 'ipin2023' / 'logfiles'
sys.path.insert(0, str(REPO / 'benchmarks'))
from bench_io import machine  # noqa: E402
from results_file import TITLE, write_section  # noqa: E402

WHOLE_RUN_LOG_S = 239.0  # the whole-run row's log: the one nearest this long
WHOLE_RUN = f'whole run --max ({WHOLE_RUN_LOG_S:.0f} s log)'  # the row's name (an interface)
PHONES_P99_MS = 50.0


def say(msg: str) -> None:
    print(f'[bench] {msg}', flush=True)


@dataclass
class Row:
    metric: str
    value: str
    target: str = '-'
    met: bool | None = None  # None: no target
    how: str = ''

    def cells(self) -> list[str]:
        met = '-' if self.met is None else ('yes' if self.met else '**no**')
        return [self.metric, self.value, self.target, met, self.how]


def section(title: str, metrics: list[tuple[str, str]], fn: Callable[[], list[Row]]
            ) -> list[Row]:
    """fn's rows; if it raises, one 'did not finish' row per metric it would have given."""
    say(title)
    t0 = time.monotonic()
    try:
        rows = fn()
    except (Exception, subprocess.TimeoutExpired) as exc:  # noqa: BLE001 (any failure: a row)
        reason = f'{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc) else ""}'
        say(f'  did not finish after {time.monotonic() - t0:.0f} s: {reason}')
        return [Row(m, f'did not finish: {reason[:160]}', target, False, title)
                for m, target in metrics]
    say(f'  {time.monotonic() - t0:.0f} s')
    return rows


# ----------------------------------------------------------------------------- processes


class NodeMonitor:
    """Samples CPU time and RSS of the processes of a running `ipin-loc run` (the runner
    itself as 'runner')."""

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

    def _name(self, proc) -> str | None:
        if proc.pid == self.root.pid:
            return 'runner'
        cmd = ' '.join(proc.cmdline())
        return next((n for n in (*NODES, 'container') if f'ipin_loc_nodes.{n}' in cmd
                     or f'ipin_loc_nodes.runtime.{n}' in cmd), None)

    def _loop(self, period: float) -> None:
        import psutil

        while not self._stop.is_set():
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.Error:
                return
            now = time.monotonic()
            for p in procs:
                try:
                    name = self._name(p)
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

    def percent(self, name: str) -> float:
        span = self.last_seen.get(name, 0) - self.first_seen.get(name, 0)
        return 100 * (self.cpu.get(name, 0) - self.first_cpu.get(name, 0)) / span if span > 0 \
            else float('nan')

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def run_graph(model: Path, log: Path, out: Path, extra: list[str], domain: int,
              timeout: float, on_started=None) -> tuple[float, NodeMonitor, str]:
    """(wall s of the whole command, its monitor, its output) of one `ipin-loc run`."""
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # the command starts as a user's does
    cmd = [str(REPO / '.venv' / 'bin' / 'ipin-loc'), 'run', '--model', str(model), '--log',
           str(log), '--out', str(out), '--quiet', '--no-progress', '--domain-id', str(domain),
           *extra]
    if not Path(cmd[0]).exists():
        cmd[:1] = [sys.executable, '-m', 'ipin_loc_nodes.cli']
    t = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    mon = NodeMonitor(proc.pid)
    if on_started:
        on_started(mon)
    try:
        output, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    finally:
        mon.stop()
    wall = time.monotonic() - t
    if proc.returncode != 0:
        keep = out.with_suffix('.failed.log')
        keep.write_text(output)
        raise RuntimeError(f'ipin-loc run exited {proc.returncode} (output in {keep}): '
                           f'{output.strip().splitlines()[-1] if output.strip() else ""}')
    return wall, mon, output


SUMMARY = re.compile(r'([0-9.]+) s of log in ([0-9.]+) s \(real-time factor ([0-9.]+); player '
                     r'([0-9.]+) s, graph start-up ([0-9.]+) s')


def summary_of(output: str) -> dict[str, float]:
    found = SUMMARY.search(output)
    if not found:
        raise RuntimeError(f'no summary line in the output of ipin-loc run: {output[-300:]}')
    return dict(zip(('log_s', 'wall_s', 'rtf', 'player_s', 'startup_s'),
                    map(float, found.groups())))


# ----------------------------------------------------------------------------- latency


def _stamp_of_cdr(data: bytes) -> float:
    """The header stamp of a serialized stamped message (it leads every one of them)."""
    from ipin_loc_msgs_py.stamps import stamp_to_seconds

    return stamp_to_seconds(*struct.unpack_from('<iI', data, 4))


def trimmed_log(log: Path, out: Path, lead_s: float, duration_s: float) -> Path:
    """The log from `lead_s` before its first landmark on, `duration_s` of it, header kept:
    a real-time run outputs rows from its first seconds on (a whole log has 40-80 s of set-up
    before its first landmark, when the graph has nothing to say)."""
    from ipin_loc_nodes.evaal.protocol import line_timestamp

    lines = log.read_text(encoding='utf-8', errors='replace').splitlines()
    t0 = next(line_timestamp(line) for line in lines if line.startswith('POSI;'))
    start = t0 - lead_s
    kept = [line for line in lines if line.startswith('%') or (
        (t := line_timestamp(line)) is not None and start <= t < start + duration_s)]
    out.write_text('\n'.join(kept) + '\n', encoding='utf-8')
    return out


def window_end(t: float, stride_s: float) -> float:
    """End of the window that completes the output row at t: the first grid point >= t."""
    return float(np.ceil(t / stride_s - 1e-9) * stride_s)


class LatencyProbe:
    """Subscribes (serialized: a stamp is all it reads) /imu, /projected_pose and, with
    `stages`, every stage's output of one graph on the current ROS domain; times their
    arrivals."""

    def __init__(self, namespace: str = '', context=None, stages: bool = True) -> None:
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from sensor_msgs.msg import Image, Imu

        from ipin_loc_msgs_py import qos, topics

        from ipin_loc_nodes.node_common import OwnedContext, spin_in_thread

        self._context = OwnedContext(context)
        self.node = rclpy.create_node('latency_probe', namespace=namespace,
                                      context=self._context.context)
        self.imu: list[tuple[float, float]] = []
        self.out: list[tuple[float, float]] = []

        def arrived(into: list):
            return lambda data: into.append((_stamp_of_cdr(data), time.monotonic()))

        sub = self.node.create_subscription
        sub(Imu, topics.IMU.lstrip('/'), arrived(self.imu), qos.STREAM, raw=True)
        sub(PoseWithCovarianceStamped, topics.PROJECTED_POSE.lstrip('/'), arrived(self.out),
            qos.STREAM, raw=True)
        self.stages: dict[str, dict[float, float]] = {}
        for msg_type, topic in ((Image, topics.IMU_WINDOWS),
                                (PoseWithCovarianceStamped, topics.PDR_POSE),
                                (PoseWithCovarianceStamped, topics.FUSED_POSE)) if stages else ():
            seen = self.stages.setdefault(topic, {})
            sub(msg_type, topic.lstrip('/'), lambda d, a=seen: a.setdefault(
                round(_stamp_of_cdr(d), 6), time.monotonic()), qos.STREAM, raw=True)
        self.executor = spin_in_thread(self._context.context, [self.node])

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._context.close()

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
        """Per output row: its arrival minus the arrival of the /imu sample that closed it."""
        walls = self._closing_walls(stride_s)
        return np.array([(wall - c) * 1e3 for (_, wall), c in zip(self.out, walls)
                         if c is not None])

    def stage_latencies_ms(self, stride_s: float) -> dict[str, np.ndarray]:
        """Per hop (closing sample -> window -> PDR pose -> fused pose -> projected pose)."""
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


# ----------------------------------------------------------------------------- sections


class Bench:
    """What the sections share: the logs, the model, a scratch folder, results so far."""

    def __init__(self, args, logs: list[Path], tmp: Path) -> None:
        self.args = args
        self.logs = logs
        self.tmp = tmp
        self.model: Path | None = args.model
        self.trained = None
        self.loc = None
        self.largest = max(logs, key=lambda p: p.stat().st_size)
        self.durations: dict[Path, float] = {}
        self.max_csv: Path | None = None
        self.sp_rss_mb: float | None = None

    def duration(self, log: Path) -> float:
        if log not in self.durations:
            from ipin_loc_nodes.data.getsensordata import parse_logfile

            self.durations[log] = parse_logfile(log).duration
        return self.durations[log]

    def stride(self) -> float:
        return self.trained.window.stride_s

    # 1 --------------------------------------------------------------------------------
    def training(self) -> list[Row]:
        from ipin_loc_nodes.offline.training import TrainConfig, load_logs, train_bundle

        t = time.perf_counter()
        self.model = train_bundle(load_logs(self.logs), self.tmp / 'model', TrainConfig(),
                                  progress=lambda _m: None)
        train_s = time.perf_counter() - t
        return [Row(f'training time, {len(self.logs)} logs', f'{train_s / 60:.1f} min',
                    '< 20 min', train_s < 1200, '`train_bundle` (all models), wall clock')]

    def load_model(self) -> None:
        from ipin_loc_nodes.data.model import Model
        from ipin_loc_nodes.offline.pipeline import Localizer

        self.trained = Model.load(self.model)
        self.loc = Localizer.from_model(self.trained)

    def per_log(self) -> list[Row]:
        from ipin_loc_nodes.bag.converter import convert
        from ipin_loc_nodes.data.getsensordata import parse_logfile
        from ipin_loc_nodes.offline.pipeline import run_batch

        conv, batch, parse = [], [], {}
        for p in self.logs:
            t = time.perf_counter()
            convert(p, self.tmp / 'bag.mcap', datum=self.trained.frame)
            conv.append(time.perf_counter() - t)
            t = time.perf_counter()
            log = parse_logfile(p)
            parse[p] = time.perf_counter() - t
            self.durations[p] = log.duration
            t = time.perf_counter()
            run_batch(self.loc, log.without_landmarks())
            batch.append(time.perf_counter() - t)
        big = self.largest
        return [
            Row('parse time of the largest log', f'{parse[big]:.2f} s', '< 1 s', parse[big] < 1,
                f'`parse_logfile` on {big.name} ({big.stat().st_size / 2**20:.1f} MB)'),
            Row('conversion time per log (logfile -> MCAP)',
                f'mean {np.mean(conv):.2f} s, max {np.max(conv):.2f} s', '-', None,
                f'`convert()` on each of {len(self.logs)} logs, parse included'),
            Row('batch `run` time per log', f'mean {np.mean(batch):.2f} s, max '
                f'{np.max(batch):.2f} s', '-', None,
                f'`run_batch` on each of {len(self.logs)} logs'),
        ]

    # 2 --------------------------------------------------------------------------------
    def startup(self) -> list[Row]:
        from bench_startup import NODES as STARTUP_NODES
        from bench_startup import measure

        repeat = self.args.startup_repeat
        got = measure([REPO], Path(self.model).resolve(), repeat, nodes=True)[REPO]
        five, single = got['five processes'], got['single process']
        alone = ', '.join(f'{n} {got[f"alone {n}"]:.2f} s (import {got[f"import {n}"]:.2f})'
                          for n in STARTUP_NODES)
        return [
            Row('graph start-up', f'{five:.2f} s (five processes), {single:.2f} s (single '
                'process)', '<= 2 s (five), <= 1.5 s (one)', five <= 2.0 and single <= 1.5,
                f'benchmarks/bench_startup.py, median of {repeat}: `ipin-loc graph --qos replay` '
                "[--single-process] from the command to every node's output matched (what "
                '`ipin-loc run` waits for), bytecode compiled by `make setup`'),
            Row('start-up of each node alone', alone, '-', None,
                'bench_startup.py: `python -m ipin_loc_nodes.<node>` to its ready line (and '
                "`python -c 'import ipin_loc_nodes.<node>'`), median"),
        ]

    # 3 --------------------------------------------------------------------------------
    def whole_run(self) -> list[Row]:
        log = min(self.logs, key=lambda p: abs(self.duration(p) - WHOLE_RUN_LOG_S))
        runs = []
        for i in range(self.args.whole_run_repeat):
            with lease_domain() as lease:
                runs.append(run_graph(self.model, log, self.tmp / f'whole{i}.csv', ['--max'],
                                      lease.id, timeout=600))
        walls = [w for w, _, _ in runs]
        best = int(np.argmin(walls))
        wall, mon, output = runs[best]
        s = summary_of(output)
        rtf = s['log_s'] / wall
        cpu = ', '.join(f'{n} {mon.cpu.get(n, 0):.1f}' for n in ('runner', *NODES))
        return [
            Row(WHOLE_RUN, f'{rtf:.1f}x ({s["log_s"]:.1f} s of log in {wall:.2f} s: graph '
                f'start-up {s["startup_s"]:.1f} s, replay {s["wall_s"]:.2f} s); all runs '
                + ', '.join(f'{w:.2f} s' for w in walls), '>= 35x', rtf >= 35.0,
                f'wall time of the whole `ipin-loc run --max` command on {log.name} (the log '
                f'nearest {WHOLE_RUN_LOG_S:.0f} s), conversion and start-up included; the best '
                f'of {len(walls)}'),
            Row('where the time goes, whole run --max (CPU s per process)', cpu, '-', None,
                'psutil user+system time of the runner and each node process, the same run'),
        ]

    # 4 --------------------------------------------------------------------------------
    def graph_max(self) -> list[Row]:
        from ipin_loc_nodes.data.estimates import read_est_csv
        from ipin_loc_nodes.data.getsensordata import parse_logfile
        from ipin_loc_nodes.offline.pipeline import run_batch

        log = parse_logfile(self.largest)
        self.max_csv = self.tmp / 'max.csv'
        with lease_domain() as lease:
            wall, mon, output = run_graph(self.model, self.largest, self.max_csv, ['--max'],
                                          lease.id, timeout=600)
        est = read_est_csv(self.max_csv)
        ref = run_batch(self.loc, log.without_landmarks()).estimates
        same = len(est) == len(ref) and bool(np.all(np.hypot(est.x - ref.x, est.y - ref.y) < 1e-6))
        s = summary_of(output)
        return [
            Row('graph real-time factor at --max', f'{s["rtf"]:.1f}x ({s["log_s"]:.0f} s of log '
                f'in {s["wall_s"]:.2f} s: player {s["player_s"]:.2f} s, then the last rows)',
                '>= 30x', s['rtf'] >= 30 and same,
                f'`ipin-loc run --max` on {self.largest.name}, first played message to last row '
                f'(its summary line); rows == batch: {same} ({len(est)} rows, zero loss)'),
            Row('the same, node start-up included', f'{s["log_s"] / wall:.1f}x ({wall:.1f} s '
                f'wall, of which start-up {s["startup_s"]:.1f} s)', '-', None,
                'wall time of the whole `ipin-loc run --max` command incl. conversion'),
        ]

    # 5 --------------------------------------------------------------------------------
    def latency(self) -> list[Row]:
        source = self.args.latency_log or min(self.logs, key=self.duration)
        duration = self.args.latency_duration
        lat_log = trimmed_log(source, self.tmp / f'rate1_{source.name}', 5.0, duration)
        with lease_domain() as lease:
            os.environ['ROS_DOMAIN_ID'] = str(lease.id)
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
            probe = LatencyProbe()

            def started(m: NodeMonitor) -> None:
                def mark_later():  # CPU % after start-up: from the first IMU message on
                    while not probe.imu and m.root.is_running():
                        time.sleep(0.05)
                    m.mark()
                threading.Thread(target=mark_later, daemon=True).start()

            try:
                _, mon, _ = run_graph(self.model, lat_log, self.tmp / 'rate1.csv',
                                      ['--rate', '1'], lease.id, timeout=duration + 300,
                                      on_started=started)
            finally:
                probe.close()
        lat = probe.latencies_ms(self.stride())
        hops = probe.stage_latencies_ms(self.stride())
        p99 = float(np.percentile(lat, 99))
        pct = {n: mon.percent(n) for n in NODES}
        rss = {n: mon.rss.get(n, 0) / 2**20 for n in NODES}
        return [
            Row('end-to-end latency at --rate 1', f'p50 {np.percentile(lat, 50):.1f} ms, p99 '
                f'{p99:.1f} ms (n = {len(lat)})', 'p99 < 20 ms', p99 < 20,
                f'{source.name} from 5 s before its first landmark, {duration:g} s of it: the '
                '/imu sample that closes a window -> the /projected_pose it completes, both seen '
                'by one probe process'),
            Row('where the latency goes at --rate 1 (p50 / p99 per hop)',
                ', '.join(f'{k} {np.percentile(v, 50):.1f} / {np.percentile(v, 99):.1f} ms'
                          for k, v in hops.items() if len(v)), '-', None,
                "arrival of each stage's message of one output row at the same probe"),
            Row('CPU per node at --rate 1 (% of one core)',
                ', '.join(f'{n} {pct[n]:.1f}' for n in NODES) + f'; all {sum(pct.values()):.1f}',
                'all < 15 %', sum(pct.values()) < 15,
                'psutil CPU time over the playback (after start-up) / wall time'),
            Row('resident memory per node at --rate 1 (peak MB)',
                ', '.join(f'{n} {rss[n]:.0f}' for n in NODES), 'each < 400 MB',
                max(rss.values()) < 400, 'psutil RSS'),
        ]

    # 6 --------------------------------------------------------------------------------
    def executor(self) -> list[Row]:
        from bench_executor import KINDS, measure

        per_msg = []
        with lease_domain() as lease:
            for kind in KINDS:
                count, _, cpu = measure(kind, 10000, lease.id)
                per_msg.append(f'{kind} {cpu / max(count, 1) * 1e6:.0f} us')
        return [Row('CPU per message of a bare subscriber, by executor', ', '.join(per_msg), '-',
                    None, '`benchmarks/bench_executor.py`: 10000 sensor_msgs/Imu, subscriber CPU '
                    'time / messages; the nodes use events')]

    # 7 --------------------------------------------------------------------------------
    def single_process(self) -> list[Row]:
        from ipin_loc_nodes.data.estimates import read_est_csv

        out = self.tmp / 'sp.csv'
        with lease_domain() as lease:
            _, mon, output = run_graph(self.model, self.largest, out,
                                       ['--max', '--single-process'], lease.id, timeout=600)
        s = summary_of(output)
        same = None
        if self.max_csv is not None and self.max_csv.exists():
            same = read_est_csv(out).x.tolist() == read_est_csv(self.max_csv).x.tolist()
        self.sp_rss_mb = mon.rss.get('container', 0) / 2**20
        return [Row('single-process memory', f'{self.sp_rss_mb:.0f} MB peak RSS for all five '
                    f'nodes; real-time factor {s["rtf"]:.1f}x at --max, rows == five-process '
                    f'rows: {same}', '<= 450 MB', self.sp_rss_mb <= 450 and same is not False,
                    f'`ipin-loc run --max --single-process` on {self.largest.name}, psutil RSS of '
                    'the one node process')]

    # 8 --------------------------------------------------------------------------------
    def phones_trial(self, mcaps: list[Path], n: int) -> dict:
        """n phones at --rate 1 in one single-process graph: p99 latency over all, loss."""
        from ipin_loc_nodes.node_common import OwnedContext

        duration = self.args.phones_duration
        folder = self.tmp / f'phones{n}'
        folder.mkdir(exist_ok=True)
        for i in range(n):  # distinct names: one CSV each
            target = folder / f'p{i:02d}_{mcaps[i % len(mcaps)].name}'
            if not target.exists():
                target.symlink_to(mcaps[i % len(mcaps)])
        # One log runs un-namespaced (runner.phones_of), several as phone_00, phone_01, ...
        namespaces = [''] if n == 1 else [f'phone_{i:02d}' for i in range(n)]
        with lease_domain() as lease:
            os.environ['ROS_DOMAIN_ID'] = str(lease.id)
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
            context = OwnedContext()
            probes = [LatencyProbe(ns, context.context, stages=False) for ns in namespaces]

            def started(m: NodeMonitor) -> None:
                def mark_later():
                    while not all(p.imu for p in probes) and m.root.is_running():
                        time.sleep(0.05)
                    m.mark()
                threading.Thread(target=mark_later, daemon=True).start()

            ok, error = True, ''
            try:
                _, mon, _ = run_graph(self.model, folder, self.tmp / f'out{n}',
                                      ['--single-process', '--rate', '1', '--timeout',
                                       f'{duration + 300:g}'],
                                      lease.id, timeout=duration + 360, on_started=started)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                ok, error, mon = False, str(exc).strip().splitlines()[-1], None
            finally:
                for p in probes:
                    p.close()
                context.close()
        lat = np.concatenate([p.latencies_ms(self.stride()) for p in probes])
        p99 = float(np.percentile(lat, 99)) if len(lat) else float('inf')
        return {'n': n, 'ok': ok and p99 <= PHONES_P99_MS, 'lossless': ok, 'p99': p99,
                'rows': len(lat), 'error': error,
                'rss_mb': mon.rss.get('container', 0) / 2**20 if mon else float('nan'),
                'cpu_pct': mon.percent('container') if mon else float('nan')}

    def phones(self) -> list[Row]:
        from ipin_loc_nodes.bag.converter import convert

        folder = self.tmp / 'phone_logs'
        folder.mkdir(exist_ok=True)
        mcaps = []
        for log in sorted(self.logs)[:self.args.max_phones]:  # converted once, for every trial
            mcap = folder / f'{log.stem}.mcap'
            text = trimmed_log(log, folder / log.name, 5.0, self.args.phones_duration)
            convert(text, mcap, datum=self.trained.frame, datum_source='model')
            mcaps.append(mcap)
        trials: list[dict] = []

        def trial(n: int) -> dict:
            say(f'  {n} phones at --rate 1 for {self.args.phones_duration:g} s of log')
            t = self.phones_trial(mcaps, n)
            say(f'    p99 {t["p99"]:.1f} ms over {t["rows"]} rows, lossless {t["lossless"]}, '
                f'CPU {t["cpu_pct"]:.0f} % of a core, RSS {t["rss_mb"]:.0f} MB {t["error"]}')
            trials.append(t)
            return t

        # Up from the target (20) while it holds, down by halves when it does not.
        n = self.args.phones_start
        if trial(n)['ok']:
            while len(trials) < self.args.phones_trials and n < self.args.max_phones:
                n = min(self.args.max_phones, int(n * 1.6))
                if not trial(n)['ok']:
                    break
        else:
            while len(trials) < self.args.phones_trials and n > 1:
                n //= 2
                if trial(n)['ok']:
                    break
        good = [t for t in trials if t['ok']]
        best = max(good, key=lambda t: t['n']) if good else None
        detail = '; '.join(f'{t["n"]}: p99 {t["p99"]:.0f} ms, '
                           f'{"lossless" if t["lossless"] else "FAILED: " + t["error"][:60]}'
                           for t in trials)
        how = ('`ipin-loc run --single-process --rate 1` with N logs (MCAPs of the logs from 5 s '
               f'before their first landmark, {self.args.phones_duration:g} s each), a probe per '
               'phone; N from 20 up by 1.6x while p99 <= 50 ms and nothing lost, else down by '
               f'halves: {detail}')
        if best is None:
            return [Row('phones in real time', '0 phones', '>= 20', False, how),
                    Row('per phone in one process (CPU, memory)', '-', '<= 150 MB', False, how)]
        per_cpu = best['cpu_pct'] / best['n']
        per_mb = best['rss_mb'] / best['n']
        marginal = ''
        if self.sp_rss_mb and best['n'] > 1:
            marginal = (f', {(best["rss_mb"] - self.sp_rss_mb) / (best["n"] - 1):.0f} MB more '
                        'per phone than one phone alone')
        return [
            Row('phones in real time', f'{best["n"]} phones (p99 {best["p99"]:.1f} ms, '
                f'{best["rows"]} rows)', '>= 20', best['n'] >= 20, how),
            Row('per phone in one process (CPU, memory)', f'{per_cpu:.1f} % of a core, '
                f'{per_mb:.0f} MB ({best["rss_mb"]:.0f} MB for {best["n"]} phones{marginal})',
                '<= 150 MB', per_mb <= 150,
                'the one node process (psutil) in the largest trial that held: CPU over the '
                'playback / wall / N, peak RSS / N'),
        ]

    # 9 --------------------------------------------------------------------------------
    def evaal(self) -> list[Row]:
        from bench_evaal import evaal_rows

        rows = []
        for metric, value, target, how in evaal_rows(Path(self.model), self.logs, self.tmp):
            number = float(re.match(r'[-0-9.]+', value)[0])
            met = number > 1 if 'real-time' in metric else number > 0
            rows.append(Row(metric, value, target, met, how))
        return rows

    # 10 -------------------------------------------------------------------------------
    def parse_memory(self) -> list[Row]:
        """Hook for benchmarks/bench_parse_memory.py (issue 19): its `rows(logs, tmp)` gives
        (metric, value, target, met, how) tuples, among them 'parse memory'."""
        try:
            module = importlib.import_module('bench_parse_memory')
        except ModuleNotFoundError:
            return [Row('parse memory', 'not measured: benchmarks/bench_parse_memory.py is not '
                        'there yet', '-', None, '')]
        return [Row(*r) for r in module.rows(self.logs, self.tmp)]


# ----------------------------------------------------------------------------- RESULTS.md


def cpu_model() -> str:
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=True).stdout
        return next(line.split(':', 1)[1].strip() for line in out.splitlines()
                    if line.startswith('Model name'))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return machine()


def write_results(out: Path, rows: list[Row], source: str, started: float,
                  load0: tuple[float, ...]) -> str:
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=REPO, text=True,
                            capture_output=True).stdout.strip() or '?'
    load1 = os.getloadavg()
    head = (f'{TITLE}\n'
            f'Date: {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started))}. CPU: '
            f'{cpu_model()} ({os.cpu_count()} logical CPUs; {machine()}). Load average '
            f'(1 min) {load0[0]:.2f} at the start, {load1[0]:.2f} at the end. Commit {commit}. '
            f'Data: {source}. Command: `make bench` (`python benchmarks/run_benchmarks.py`), '
            f'{(time.time() - started) / 60:.1f} min. Met: whether the value meets its target '
            "('-': no target).\n\n")
    table = ['| metric | value | target | met | how measured |', '| --- | --- | --- | --- | --- |']
    table += ['| ' + ' | '.join(c.replace('|', '/') for c in r.cells()) + ' |' for r in rows]
    text = head + '\n'.join(table) + '\n'
    # its own section of RESULTS.md; every other section (other scripts') stays as it is
    write_section('bench', text.removeprefix(f'{TITLE}\n'), 'make bench', out)
    out.with_suffix('.json').write_text(json.dumps(
        {'rows': [asdict(r) for r in rows], 'cpu': cpu_model(), 'source': source,
         'date_utc': time.strftime('%Y-%m-%dT%H:%MZ', time.gmtime(started))}, indent=2) + '\n')
    return text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA, help='folder of logs')
    parser.add_argument('--model', type=Path, help='use this bundle instead of training one')
    parser.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'RESULTS.md')
    parser.add_argument('--only', nargs='*', metavar='SECTION',
                        help='run only these sections (method names of Bench), e.g. phones')
    parser.add_argument('--startup-repeat', type=int, default=3)
    parser.add_argument('--whole-run-repeat', type=int, default=2)
    parser.add_argument('--latency-log', type=Path,
                        help='log for the --rate 1 run (default: the shortest one)')
    parser.add_argument('--latency-duration', type=float, default=60.0,
                        help='log seconds of the --rate 1 run')
    parser.add_argument('--phones-duration', type=float, default=40.0,
                        help='log seconds streamed per phone in the phones benchmark')
    parser.add_argument('--phones-start', type=int, default=20)
    parser.add_argument('--phones-trials', type=int, default=3)
    parser.add_argument('--max-phones', type=int, default=38)
    parser.add_argument('--keep-scratch', action='store_true',
                        help="keep the scratch folder (model, CSVs, failed runs' output)")
    args = parser.parse_args()

    from ipin_loc_nodes.offline.training import find_logs

    started, load0 = time.time(), os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix='ipin-bench-'))
    logs = find_logs([args.data]) if args.data.is_dir() else []
    source = f'real logs in {args.data}'
    if not logs:
        from ipin_loc_nodes.sim import simulate

        logs = simulate(tmp / 'sim', seed=0, n_train=4, n_test=1)
        source = f'no real logs at {args.data}: 5 simulated logs'
    say(f'{len(logs)} logs ({source}); scratch {tmp}')
    bench = Bench(args, logs, tmp)
    rows: list[Row] = []
    if args.model is None:
        rows += section('training on every log', [(f'training time, {len(logs)} logs',
                                                   '< 20 min')], bench.training)
        if bench.model is None:
            write_results(args.out, rows, source, started, load0)
            return 1
    bench.load_model()
    sections = [
        ('per_log', 'parse, conversion and batch time per log',
         [('parse time of the largest log', '< 1 s')]),
        ('startup', 'graph start-up', [('graph start-up', '<= 2 s (five), <= 1.5 s (one)')]),
        ('whole_run', WHOLE_RUN, [(WHOLE_RUN, '>= 35x')]),
        ('graph_max', 'graph at --max on the largest log',
         [('graph real-time factor at --max', '>= 30x')]),
        ('latency', 'graph at --rate 1', [('end-to-end latency at --rate 1', 'p99 < 20 ms'),
                                          ('CPU per node at --rate 1 (% of one core)',
                                           'all < 15 %'),
                                          ('resident memory per node at --rate 1 (peak MB)',
                                           'each < 400 MB')]),
        ('executor', 'executor cost per message',
         [('CPU per message of a bare subscriber, by executor', '-')]),
        ('single_process', 'single-process graph at --max', [('single-process memory',
                                                              '<= 450 MB')]),
        ('phones', 'phones in real time', [('phones in real time', '>= 20'),
                                           ('per phone in one process (CPU, memory)',
                                            '<= 150 MB')]),
        ('evaal', 'EvaalAPI client against the local test server',
         [('EvaalAPI online real-time factor at --max', '> 1x')]),
        ('parse_memory', 'parse memory', [('parse memory', '-')]),
    ]
    for name, title, metrics in sections:
        if args.only and name not in args.only:
            continue
        rows += section(title, metrics, getattr(bench, name))
    text = write_results(args.out, rows, source, started, load0)
    print()
    print(text)
    failed = any('did not finish' in r.value or 'FAILED' in r.how for r in rows)
    if args.keep_scratch or failed:  # a failed run's output is kept there
        say(f'scratch kept: {tmp}')
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
