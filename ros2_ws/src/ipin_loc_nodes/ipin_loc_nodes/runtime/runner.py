"""`ipin-loc run` streaming: a log through the five-process graph into EST.csv.

The runner process holds one ROS node per phone (runtime.listener.RunListener): it plays the
MCAP (bag.player, lossless),
listens to /initialpose (for t0), /projected_pose (the rows), /diagnostics (readiness,
errors) and /stream_marks, records pose topics on request, and publishes /end_of_log after the
player is done. kalman_fusion waits on the marks (`wait_for_marks`): the end of the log
travels down the graph in-band, behind the last message (bag.player's final mark, then each
node's), and projection's final mark says how many rows it sent, so the runner stops as soon
as that many are in, whatever the order in which marks, rows and /diagnostics arrive; a dead
node, a stalled graph or the overall timeout end it with RunError.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message

from ipin_loc_msgs_py import qos, topics
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes import conversions
from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.format import McapFormatError
from ipin_loc_nodes.bag.player import PlayError, PlayOptions, PlayStats, play
from ipin_loc_nodes.bag.reader import iter_raw_messages, read_summary
from ipin_loc_nodes.core.projection import check_start_in_model_area
from ipin_loc_nodes.data.estimates import Estimates, write_est_csv
from ipin_loc_nodes.data.getsensordata import summarize_logfile
from ipin_loc_nodes.data.landmarks import first_landmark_pose
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.runtime.dds_profile import use_profile
from ipin_loc_nodes.runtime.domain_lease import DomainBusyError, lease_domain
from ipin_loc_nodes.runtime.listener import Listeners, RunListener
from ipin_loc_nodes.runtime.process_graph import ProcessGraph

READY_TIMEOUT_S = 120.0  # node start-up (imports, model load) on a busy 2-core machine
ACK_TIMEOUT_S = 300.0  # the player's wait for the graph to take its last messages
STALL_S = 20.0  # after the player: give up when no node has received anything for this long


class RunError(RuntimeError):
    """The streaming run failed: the message says why (node died, timeout, bad input)."""


@dataclass
class StreamResult:
    out: Path
    rows: int
    log_s: float
    wall_s: float
    play_wall_s: float
    start_wall_s: float
    domain_id: int
    recorded: dict[str, int] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        """Log seconds per wall second, from the first played message to the last row."""
        return self.log_s / self.wall_s if self.wall_s > 0 else float('inf')

    def summary(self) -> str:
        text = (f'ipin-loc run: {self.rows} rows -> {self.out}; {self.log_s:.1f} s of log in '
                f'{self.wall_s:.2f} s (real-time factor {self.real_time_factor:.1f}; player '
                f'{self.play_wall_s:.2f} s, graph start-up {self.start_wall_s:.1f} s, '
                f'ROS_DOMAIN_ID {self.domain_id})')
        if self.recorded:
            text += f'; recorded {sum(self.recorded.values())} messages'
        return text


def expected_rows(t0: float, t_end: float, period_s: float) -> int:
    """Points of the fusion's output grid quantize(t0 + k * period) <= t_end (a sanity bound:
    the last rows are those the PDR reached, a window or so before the log's end)."""
    if t_end < t0:
        return 0
    k = int((t_end - t0) / period_s) + 2
    while k > 0 and quantize_seconds(t0 + (k - 1) * period_s) > t_end:
        k -= 1
    return k


@dataclass
class RunInput:
    """One log, checked: what the player plays and where the log ends as the batch path sees
    it. A .txt is converted to `mcap` by `convert_input`."""

    log: Path
    t_end: float
    mcap: Path | None = None  # the .mcap itself, or the conversion once it is written


def check_input(log: Path, model: Model) -> RunInput:
    """The log read and its start checked, before any node starts: the first landmark must
    lie where the model was trained (kalman_fusion checks it again, for graphs that other
    players feed). t_end: the .txt's end, or the last message of an .mcap."""
    try:
        if log.suffix != '.mcap':
            summary = summarize_logfile(log)  # flat memory; convert reads it again, as flat
            summary.require_motion_sensors()
            _, x0, y0, _ = first_landmark_pose(summary, model.frame)
            checked = RunInput(log, quantize_seconds(summary.t_end))
        else:
            summary = read_summary(log)
            if topics.INITIAL_POSE not in summary.topics:
                raise RunError(f'{log}: no {topics.INITIAL_POSE} (convert it with --model so '
                               'that the first landmark gives the starting pose)')
            _, x0, y0, _ = first_initial_pose(log, model.frame)
            checked = RunInput(log, quantize_seconds(summary.end_ns * 1e-9), mcap=log)
        check_start_in_model_area(model.path_projector(), x0, y0, model.fusion)
        return checked
    except (McapFormatError, OSError) as exc:
        raise RunError(f'{log}: {exc}') from None
    except ValueError as exc:  # LogfileError (names the file), no landmark, another building
        raise RunError(str(exc)) from None


def convert_input(checked: RunInput, model: Model, workdir: Path) -> Path:
    """The MCAP to play: a .txt converted in the model's frame (while the nodes start)."""
    if checked.mcap is None:
        mcap = workdir / (checked.log.stem + '.mcap')
        try:
            convert(checked.log, mcap, datum=model.frame, datum_source='model')
        except OSError as exc:
            raise RunError(f'{checked.log}: {exc}') from None
        except ValueError as exc:  # LogfileError: names the file
            raise RunError(str(exc)) from None
        checked.mcap = mcap
    return checked.mcap


def first_initial_pose(mcap: Path, frame: LocalFrame) -> tuple[float, float, float, int]:
    """(t, x, y, floor) of the MCAP's first /initialpose, decoded as kalman_fusion does."""
    for _, _, data in iter_raw_messages(mcap, topics=[topics.INITIAL_POSE]):
        return conversions.initial_pose_from_msg(
            deserialize_message(data, PoseWithCovarianceStamped), frame)
    raise ValueError(f'{mcap}: no {topics.INITIAL_POSE} message')


@dataclass
class Phone:
    """One log of a run: its graph's namespace, its output, and what its run found."""

    log: Path
    out: Path
    namespace: str = ''
    mcap: Path | None = None
    t_end: float = 0.0
    listener: RunListener | None = None
    stats: PlayStats | None = None
    play_wall_s: float = 0.0
    wall_s: float = 0.0


def phones_of(logs: list[Path], out: Path) -> list[Phone]:
    """One log: out is its CSV, as always. Several: one graph per phone, namespaces phone_00,
    phone_01, ..., each written to out/<log name>.csv."""
    if len(logs) == 1:
        return [Phone(logs[0], out)]
    return [Phone(log, out / f'{log.stem}.csv', f'phone_{i:02d}') for i, log in enumerate(logs)]


def run_streaming(args, model: Model) -> list[StreamResult]:
    """Run the logs through the graph (one namespaced graph per phone); args as `ipin-loc run`
    parses them. Without --domain-id the graphs get a domain id no other ipin-loc graph here
    holds (domain_lease)."""
    if args.domain_id is not None:
        return _run_streaming(args, model, args.domain_id)
    try:
        lease = lease_domain()
    except DomainBusyError as exc:
        raise RunError(str(exc)) from None
    with lease:
        return _run_streaming(args, model, lease.id)


class RunChecks:
    """One streaming run's graphs and listeners, and the checks that end it early: a node
    that died or reports an error, the timeout (args.timeout), a graph not ready in time or
    stalled, the rows. Used by `ipin-loc run` and `ipin-loc evaal` (evaal.session)."""

    def __init__(self, args, model: Model, phones: list[Phone], graphs: list[ProcessGraph],
                 stop: threading.Event) -> None:
        self.args = args
        self.model = model
        self.phones = phones
        self.graphs = graphs
        self.stop = stop
        self.deadline = time.monotonic() + (args.timeout if args.timeout else 1e9)

    def dead(self) -> dict[str, int]:
        return {(f'{g.namespaces[0]}/' if len(self.graphs) > 1 else '') + name: rc
                for g in self.graphs for name, rc in g.dead().items()}

    def error(self) -> str:
        for phone in self.phones:
            if error := phone.listener.status.error():
                return (f'{phone.namespace}/' if phone.namespace else '') + error
        return ''

    def check(self, what: str) -> None:
        """RunError when a node died, reports an error, or the run is past its timeout."""
        dead = self.dead()
        if dead:
            self.stop.set()
            names = ', '.join(f'{n} (exit {rc})' for n, rc in dead.items())
            raise RunError(f'node died {what}: {names}' + self._last_lines())
        if error := self.error():
            self.stop.set()
            raise RunError(error)
        if time.monotonic() > self.deadline:
            self.stop.set()
            raise RunError(f'timeout ({self.args.timeout:g} s) {what}')

    def _last_lines(self, n: int = 5) -> str:
        lines = []
        for graph in self.graphs:
            for name in graph.dead():
                graph.nodes[name].join_output(1.0)
                lines += [f'\n  [{name}] {line}' for line in graph.nodes[name].lines[-n:]]
        return ''.join(lines)

    def wait_until_ready(self) -> None:
        """Until every node's output is matched by the subscribers it must have."""
        # Every output has its next stage (or the runner) as subscriber; the recorder takes
        # every pose topic, --stages also /fused_pose.
        need = {}
        for node, topic in topics.NODE_OUTPUT.items():
            count = 1 + (bool(self.args.record) and topic in topics.POSE_TOPICS)
            count += bool(self.args.stages) and topic == topics.FUSED_POSE
            need[node] = (topic, count)
        ready_by = time.monotonic() + READY_TIMEOUT_S
        while waiting := [f'{p.namespace}/{n}' if p.namespace else n for p in self.phones
                          for n in p.listener.status.not_ready(need)]:
            self.check('at start-up')
            if time.monotonic() > ready_by:
                raise RunError(f'graph not ready after {READY_TIMEOUT_S:g} s: {waiting}')
            time.sleep(0.05)

    def play_all(self, show: bool) -> None:
        """Every phone's log at once (a thread each); RunError if any fails."""
        threading.Thread(target=self._watch, daemon=True).start()
        errors: list[str] = []
        threads = [threading.Thread(target=self._play, args=(p, show and i == 0, errors),
                                    daemon=True) for i, p in enumerate(self.phones)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        self.check('while playing')
        if errors:
            raise RunError(errors[0])

    def _play(self, phone: Phone, show: bool, errors: list[str]) -> None:
        sensors = (topics.IMU, topics.MAGNETIC_FIELD, topics.PRESSURE, topics.WIFI)
        counts = {t: topics.graph_readers(t) for t in (*sensors, topics.STREAM_MARKS)}
        counts[topics.STREAM_MARKS] += 1  # this listener reads them too
        played = read_summary(phone.mcap).topics
        options = PlayOptions(rate=self.args.rate or 1.0, max_speed=self.args.rate is None,
                              duration=getattr(self.args, 'duration', None),
                              wait_for_subscribers=(*(t for t in sensors if t in played),
                                                    topics.STREAM_MARKS),
                              subscriber_counts=tuple(counts.items()), wait_timeout=30.0,
                              progress=show, namespace=phone.namespace,
                              # a busy graph drains its queues slowly: lossless, not fast
                              ack_timeout=ACK_TIMEOUT_S)
        play0 = time.monotonic()
        try:
            stats = play(phone.mcap, options, node=phone.listener.player_node, stop=self.stop,
                         progress_stream=sys.stderr)
        except PlayError as exc:
            errors.append(f'player: {exc}')
            return
        phone.play_wall_s = time.monotonic() - play0
        phone.stats = stats
        if stats.interrupted:
            errors.append('player interrupted')
        elif stats.unacked_topics:
            errors.append(f'player: no acknowledgement on {stats.unacked_topics}')
        else:
            phone.listener.publish_end(phone.t_end)

    def _watch(self) -> None:
        """Stop the players as soon as a node dies or reports an error, so the run fails fast."""
        while not self.stop.wait(0.2):
            if self.dead() or self.error():
                self.stop.set()

    def wait_for_rows(self, phone: Phone) -> int:
        """After the player: until projection has ended /projected_pose and every row it
        sent is in; their number."""
        listener = phone.listener
        rows = listener.rows
        last_count, last_change = -1, time.monotonic()
        while True:
            n_rows = listener.rows_expected()
            if n_rows is not None and listener.progress.ended(topics.PROJECTED_POSE):
                return n_rows
            self.check(f'with {len(rows)} rows')
            activity = (len(rows), listener.status.activity())
            if activity != last_count:
                last_count, last_change = activity, time.monotonic()
            elif time.monotonic() - last_change > STALL_S:
                fusion = listener.status.values('kalman_fusion')
                raise RunError(f'graph stalled: {len(rows)} rows, no node received anything for '
                               f'{STALL_S:g} s (projection ended: {n_rows is not None}; '
                               f'fusion: inputs ended {fusion.get("inputs ended", "?")}, buffered '
                               f'{fusion.get("buffered events", "?")}, pending wifi fixes '
                               f'{fusion.get("pending wifi fixes", "?")}, complete to '
                               f'{fusion.get("inputs known complete to", "?")}, received '
                               f'{ {k: v for k, v in fusion.items() if k.startswith("rec")} })')
            time.sleep(0.01)

    def check_rows(self, phone: Phone, n_rows: int) -> None:
        rows = phone.listener.rows
        if len(rows) != n_rows:
            raise RunError(f'{len(rows)} rows, the fusion published {n_rows}')
        if not phone.listener.t0:
            raise RunError(f'no {topics.INITIAL_POSE} received: the log needs a first landmark')
        grid = expected_rows(phone.listener.t0[0], phone.t_end,
                             self.model.fusion.output_period_s)
        if not grid - 2 <= n_rows <= grid:
            raise RunError(f'{n_rows} rows, but the 0.5 s grid from t0 to the log end has {grid}')


def _run_streaming(args, model: Model, domain_id: int) -> list[StreamResult]:
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    use_profile()
    show = getattr(args, 'progress', True)
    logs = args.log if isinstance(args.log, list) else [args.log]
    phones = phones_of(logs, args.out)
    single = getattr(args, 'single_process', False)

    def say(text: str) -> None:
        if show:
            print(f'[run] {text}', file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix='ipin-loc-run-') as workdir:
        inputs = [check_input(phone.log, model) for phone in phones]
        wall0 = time.monotonic()
        node_output: TextIO = open(os.devnull, 'w') if args.quiet else sys.stderr
        overrides = {'kalman_fusion': {'wait_for_marks': True}}  # in-band ends, no `lag`
        namespaces = [p.namespace for p in phones]
        if single:
            graphs = [ProcessGraph(args.model, args.params, out=node_output, single_process=True,
                                   namespaces=tuple(ns for ns in namespaces if ns),
                                   overrides=overrides, qos_mode=qos.REPLAY)]
        else:
            graphs = [ProcessGraph(args.model, args.params, namespace=ns or None,
                                   out=node_output, overrides=overrides, qos_mode=qos.REPLAY)
                      for ns in namespaces]
        listeners = Listeners(model.frame, args.stages, args.record, namespaces)
        for phone, listener in zip(phones, listeners.all):
            phone.listener = listener
        stop = threading.Event()
        run = RunChecks(args, model, phones, graphs, stop)
        try:
            what = (f'{len(phones)} graphs of five nodes' if len(phones) > 1
                    else 'the five nodes') + (' in one process' if single else '')
            say(f'starting {what} on ROS_DOMAIN_ID {domain_id}')
            for graph in graphs:
                graph.start()
            # The logs are converted while the nodes start (imports, model): this process
            # has the CPU to itself while they wait on discovery.
            for phone, checked in zip(phones, inputs):
                phone.mcap, phone.t_end = convert_input(checked, model, Path(workdir)), \
                    checked.t_end
                if getattr(args, 'duration', None):
                    first = read_summary(phone.mcap).start_ns * 1e-9
                    phone.t_end = min(phone.t_end, quantize_seconds(first + args.duration))
            run.wait_until_ready()
            start_wall = time.monotonic() - wall0
            speed = ('as fast as the graph takes it' if args.rate is None
                     else f'at x{args.rate:g}')
            names = ', '.join(p.log.name for p in phones)
            say(f'graph ready after {start_wall:.1f} s; playing {names} {speed}')
            play0 = time.monotonic()
            run.play_all(show)
            say(f'played {sum(p.stats.messages for p in phones)} messages in '
                f'{time.monotonic() - play0:.1f} s; {sum(len(p.listener.rows) for p in phones)} '
                'rows so far, waiting for the end of the log to reach the last node')
            counts = {}
            for phone in phones:
                counts[phone.log] = run.wait_for_rows(phone)
                phone.wall_s = time.monotonic() - play0
            for graph in graphs:  # a surplus row (a bug) is in by the time the nodes are down
                graph.stop()
            for phone in phones:
                run.check_rows(phone, counts[phone.log])
        finally:
            stop.set()
            for graph in graphs:
                graph.stop()
            listeners.close()
            if node_output is not sys.stderr:
                node_output.close()
    results = []
    for phone in phones:
        _write_outputs(args, model, phone)
        listener = phone.listener
        results.append(StreamResult(
            out=phone.out, rows=len(listener.rows), log_s=phone.stats.log_duration_s,
            wall_s=phone.wall_s, play_wall_s=phone.play_wall_s, start_wall_s=start_wall,
            domain_id=domain_id,
            recorded=listener.recorder.counts if listener.recorder else {}))
    return results


def _write_outputs(args, model: Model, phone: Phone) -> None:
    phone.out.parent.mkdir(parents=True, exist_ok=True)
    listener = phone.listener
    write_est_csv(phone.out, Estimates.from_poses(sorted(listener.rows, key=lambda r: r.t),
                                                  model.frame))
    if args.stages:
        from ipin_loc_nodes.offline.stages import stage_path  # on purpose: the batch path's

        write_est_csv(stage_path(phone.out, 'kf'),
                      Estimates.from_poses(sorted(listener.fused, key=lambda r: r.t),
                                           model.frame))
