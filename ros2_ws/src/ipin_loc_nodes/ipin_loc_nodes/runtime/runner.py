"""`ipin-loc run` streaming: a log through the five-process graph into EST.csv.

The runner process holds one ROS node (`RunListener`): it plays the MCAP (bag.player, lossless),
listens to /initialpose (for t0), /projected_pose (the rows) and /diagnostics (readiness,
errors, the end), records pose topics on request, and publishes /end_of_log after the player
is done. Once the fusion has applied /end_of_log it reports on /diagnostics how many rows it
sent, so the runner stops as soon as the last one is in (about `lag` seconds after the player);
a dead node, a stalled graph or the overall timeout end it with RunError.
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

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header

from ipin_loc_msgs_py import qos, topics
from ipin_loc_msgs_py.frame import LocalFrame
from ipin_loc_msgs_py.stamps import quantize_seconds

from ipin_loc_nodes import conversions
from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.format import McapFormatError
from ipin_loc_nodes.bag.player import PlayError, PlayOptions, PlayStats, play
from ipin_loc_nodes.bag.reader import iter_raw_messages, read_summary
from ipin_loc_nodes.bag.recorder import PoseRecorder
from ipin_loc_nodes.core.fusion.filter import check_start_in_model_area
from ipin_loc_nodes.core.types import MapPose
from ipin_loc_nodes.data.estimates import Estimates, write_est_csv
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.landmarks import first_landmark_pose
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.node_common import new_executor, spin
from ipin_loc_nodes.offline.stages import stage_path
from ipin_loc_nodes.runtime.domain_lease import DomainBusyError, lease_domain
from ipin_loc_nodes.runtime.process_graph import ProcessGraph
from ipin_loc_nodes.runtime.readiness import GraphStatus

READY_TIMEOUT_S = 120.0  # node start-up (torch import, model load) on a busy 2-core machine
STALL_S = 20.0  # after the player: give up when no row came for lag + this long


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


def prepare_input(log: Path, model: Model, workdir: Path) -> tuple[Path, float]:
    """(MCAP to play, t_end): a .txt is converted in the model's frame; t_end is the log's end
    as the batch path sees it (the .txt), or the last message of an .mcap. Before any node
    starts, the first landmark must lie where the model was trained (kalman_fusion checks it
    again, for graphs that other players feed)."""
    try:
        if log.suffix != '.mcap':
            parsed = parse_logfile(log)
            _, x0, y0, _ = first_landmark_pose(parsed, model.frame)
            t_end = quantize_seconds(parsed.t_end)
        else:
            summary = read_summary(log)
            if topics.INITIAL_POSE not in summary.topics:
                raise RunError(f'{log}: no {topics.INITIAL_POSE} (convert it with --model so '
                               'that the first landmark gives the starting pose)')
            _, x0, y0, _ = first_initial_pose(log, model.frame)
            t_end = quantize_seconds(summary.end_ns * 1e-9)
        check_start_in_model_area(model.path_projector(), x0, y0, model.fusion)
        if log.suffix == '.mcap':
            return log, t_end
        mcap = workdir / (log.stem + '.mcap')
        convert(log, mcap, datum=model.frame, datum_source='model', parsed=parsed)
        return mcap, t_end
    except (McapFormatError, OSError) as exc:
        raise RunError(f'{log}: {exc}') from None
    except ValueError as exc:  # LogfileError (names the file), no landmark, another building
        raise RunError(str(exc)) from None


def first_initial_pose(mcap: Path, frame: LocalFrame) -> tuple[float, float, float, int]:
    """(t, x, y, floor) of the MCAP's first /initialpose, decoded as kalman_fusion does."""
    for _, _, data in iter_raw_messages(mcap, topics=[topics.INITIAL_POSE]):
        return conversions.initial_pose_from_msg(
            deserialize_message(data, PoseWithCovarianceStamped), frame)
    raise ValueError(f'{mcap}: no {topics.INITIAL_POSE} message')


class RunListener:
    """The runner's own ROS node in a private context: the rows, t0, the graph's status,
    the recorder, and the /end_of_log publisher; its executor spins in a thread."""

    def __init__(self, frame: LocalFrame, stages: bool, record: Path | None) -> None:
        self.frame = frame
        self.rows: list[MapPose] = []
        self.fused: list[MapPose] = []
        self.t0: list[float] = []
        self.status = GraphStatus()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('ipin_loc_run', context=self.context)
        self.node.create_subscription(PoseWithCovarianceStamped, topics.PROJECTED_POSE,
                                      lambda m: self.rows.append(self._pose(m)), qos.STREAM)
        if stages:
            self.node.create_subscription(PoseWithCovarianceStamped, topics.FUSED_POSE,
                                          lambda m: self.fused.append(self._pose(m)),
                                          qos.STREAM)
        self.node.create_subscription(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                                      lambda m: self.t0.append(conversions.stamp_of(m)),
                                      qos.LATCHED)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                      self.status.on_diagnostics, qos.DIAGNOSTICS)
        self.recorder = PoseRecorder(self.node, record) if record else None
        self._end_pub = self.node.create_publisher(Header, topics.END_OF_LOG, qos.LATCHED)
        self.executor = new_executor('events', self.context)
        self.executor.add_node(self.node)
        threading.Thread(target=spin, args=(self.executor,), daemon=True).start()

    def _pose(self, msg) -> MapPose:
        return conversions.map_pose_from_msg(msg, self.frame)

    def publish_end(self, t_end: float) -> None:
        self._end_pub.publish(conversions.header(t_end, topics.MAP_FRAME))

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def run_streaming(args, model: Model) -> StreamResult:
    """Run one log through the graph; args as `ipin-loc run` parses them. Without
    --domain-id the graph gets a domain id no other ipin-loc graph here holds (domain_lease)."""
    if args.domain_id is not None:
        return _run_streaming(args, model, args.domain_id)
    try:
        lease = lease_domain()
    except DomainBusyError as exc:
        raise RunError(str(exc)) from None
    with lease:
        return _run_streaming(args, model, lease.id)


class _Run:
    """One streaming run's graph and listener, and the checks that end it early."""

    def __init__(self, args, model: Model, listener: RunListener, graph: ProcessGraph,
                 stop: threading.Event) -> None:
        self.args = args
        self.model = model
        self.listener = listener
        self.graph = graph
        self.stop = stop
        self.deadline = time.monotonic() + (args.timeout if args.timeout else 1e9)

    def check(self, what: str) -> None:
        """RunError when a node died, reports an error, or the run is past its timeout."""
        dead = self.graph.dead()
        if dead:
            self.stop.set()
            names = ', '.join(f'{n} (exit {rc})' for n, rc in dead.items())
            raise RunError(f'node died {what}: {names}' + _last_lines(self.graph, dead))
        if error := self.listener.status.error():
            self.stop.set()
            raise RunError(error)
        if time.monotonic() > self.deadline:
            self.stop.set()
            raise RunError(f'timeout ({self.args.timeout:g} s) {what}')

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
        while waiting := self.listener.status.not_ready(need):
            self.check('at start-up')
            if time.monotonic() > ready_by:
                raise RunError(f'graph not ready after {READY_TIMEOUT_S:g} s: {waiting}')
            time.sleep(0.1)

    def play(self, mcap: Path, show: bool) -> PlayStats:
        threading.Thread(target=self._watch, daemon=True).start()
        options = PlayOptions(rate=self.args.rate or 1.0, max_speed=self.args.rate is None,
                              wait_for_subscribers=(topics.IMU, topics.MAGNETIC_FIELD,
                                                    topics.WIFI), wait_timeout=30.0,
                              progress=show)
        try:
            stats = play(mcap, options, node=self.listener.node, stop=self.stop,
                         progress_stream=sys.stderr)
        except PlayError as exc:
            raise RunError(f'player: {exc}') from None
        self.check('while playing')
        if stats.interrupted:
            raise RunError('player interrupted')
        if stats.unacked_topics:
            raise RunError(f'player: no acknowledgement on {stats.unacked_topics}')
        return stats

    def _watch(self) -> None:
        """Stop the player as soon as a node dies or reports an error, so the run fails fast."""
        while not self.stop.wait(0.2):
            if self.graph.dead() or self.listener.status.error():
                self.stop.set()

    def wait_for_rows(self, t_end: float) -> int:
        """After /end_of_log: until every row the fusion says it sent is in; their number."""
        rows = self.listener.rows
        stall_s = self.args.lag + STALL_S
        last_count, last_change = -1, time.monotonic()
        while True:
            n_rows = self.listener.status.fusion_rows()
            if n_rows is not None and len(rows) >= n_rows:
                break
            self.check(f'with {len(rows)} rows')
            if len(rows) != last_count:
                last_count, last_change = len(rows), time.monotonic()
            elif time.monotonic() - last_change > stall_s:
                raise RunError(f'graph stalled: {len(rows)} rows, no new one for {stall_s:g} s '
                               f'(fusion: end of log '
                               f'{"applied" if n_rows is not None else "not applied"})')
            time.sleep(0.02)
        return n_rows

    def check_rows(self, n_rows: int, t_end: float) -> None:
        rows = self.listener.rows
        if len(rows) != n_rows:
            raise RunError(f'{len(rows)} rows, the fusion published {n_rows}')
        grid = expected_rows(self.listener.t0[0], t_end, self.model.fusion.output_period_s)
        if not grid - 2 <= n_rows <= grid:
            raise RunError(f'{n_rows} rows, but the 0.5 s grid from t0 to the log end has {grid}')


def _run_streaming(args, model: Model, domain_id: int) -> StreamResult:
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    show = getattr(args, 'progress', True)

    def say(text: str) -> None:
        if show:
            print(f'[run] {text}', file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix='ipin-loc-run-') as workdir:
        mcap, t_end = prepare_input(args.log, model, Path(workdir))
        wall0 = time.monotonic()
        node_output: TextIO = open(os.devnull, 'w') if args.quiet else sys.stderr
        graph = ProcessGraph(args.model, args.params, out=node_output,
                             overrides={'kalman_fusion': {'lag': float(args.lag)}},
                             qos_mode=qos.REPLAY)
        listener = RunListener(model.frame, args.stages, args.record)
        stop = threading.Event()
        run = _Run(args, model, listener, graph, stop)
        try:
            say(f'starting the five nodes on ROS_DOMAIN_ID {domain_id} (torch and the model '
                'load in each: a few seconds)')
            graph.start()
            run.wait_until_ready()
            start_wall = time.monotonic() - wall0
            speed = ('as fast as the graph takes it' if args.rate is None
                     else f'at x{args.rate:g}')
            say(f'graph ready after {start_wall:.1f} s; playing {args.log.name} {speed}')
            play0 = time.monotonic()
            stats = run.play(mcap, show)
            play_wall = time.monotonic() - play0
            listener.publish_end(t_end)
            if not listener.t0:
                raise RunError(f'no {topics.INITIAL_POSE} received: the log needs a first '
                               'landmark')
            say(f'played {stats.messages} messages in {play_wall:.1f} s; {len(listener.rows)} '
                'rows so far, waiting for the fusion to apply the end of the log')
            n_rows = run.wait_for_rows(t_end)
            wall = time.monotonic() - play0
            time.sleep(0.2)  # a surplus row would be a bug: give it a moment to show
            run.check_rows(n_rows, t_end)
        finally:
            stop.set()
            listener.close()
            graph.stop()
            if node_output is not sys.stderr:
                node_output.close()
    _write_outputs(args, model, listener)
    return StreamResult(out=args.out, rows=len(listener.rows), log_s=stats.log_duration_s,
                        wall_s=wall, play_wall_s=play_wall, start_wall_s=start_wall,
                        domain_id=domain_id,
                        recorded=listener.recorder.counts if listener.recorder else {})


def _write_outputs(args, model: Model, listener: RunListener) -> None:
    write_est_csv(args.out, Estimates.from_poses(sorted(listener.rows, key=lambda r: r.t),
                                                 model.frame))
    if args.stages:
        write_est_csv(stage_path(args.out, 'kf'),
                      Estimates.from_poses(sorted(listener.fused, key=lambda r: r.t),
                                           model.frame))


def _last_lines(graph: ProcessGraph, dead: dict[str, int], n: int = 5) -> str:
    lines = []
    for name in dead:
        graph.nodes[name].join_output(1.0)
        lines += [f'\n  [{name}] {line}' for line in graph.nodes[name].lines[-n:]]
    return ''.join(lines)
