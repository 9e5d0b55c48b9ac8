"""`ipin-loc run` streaming: a log through the five-process graph into EST.csv.

The runner process holds one ROS node: it plays the MCAP (player.play, lossless), listens to
/initialpose (for t0), /projected_pose (the rows) and /diagnostics (start-up readiness), records
pose topics on request, and publishes /end_of_log after the player is done. Once the fusion has
applied /end_of_log it reports on /diagnostics how many rows it sent, so the runner stops as soon
as the last one is in (about `lag` seconds after the player); a dead node, a stalled graph or
the overall timeout end it with RunError.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ipin_loc_msgs_py import topics
from ipin_loc_msgs_py.local_frame import quantize_seconds

READY_TIMEOUT_S = 120.0  # node start-up (torch import, model load) on a busy 2-core machine
STALL_S = 20.0  # after the player: give up when no row came for lag + this long


class RunError(RuntimeError):
    """The streaming run failed: the message says why (node died, timeout, bad input)."""


@dataclass
class Row:
    t: float
    x: float
    y: float
    z: float
    floor: int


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
            text += f'; recorded {sum(self.recorded.values())} poses'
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


def _prepare_input(log: Path, bundle, workdir: Path) -> tuple[Path, float]:
    """(MCAP to play, t_end): a .txt is converted in the model's frame; t_end is the log's end
    as the batch path sees it (the .txt), or the last message of an .mcap. Before any node
    starts, the first landmark must lie where the model was trained (kalman_fusion checks it
    again, for graphs that other players feed)."""
    from ipin_loc_nodes.core.getsensordata import parse_logfile
    from ipin_loc_nodes.core.kalman_fusion import check_start_in_model_area
    from ipin_loc_nodes.core.pipeline import fusion_config_of, initial_pose, projector_factory
    from ipin_loc_nodes.logfile_to_mcap import convert
    from ipin_loc_nodes.mcap_ros2 import McapFormatError, read_summary

    try:
        if log.suffix != '.mcap':
            parsed = parse_logfile(log)
            _, x0, y0, _ = initial_pose(parsed, bundle.frame)
            t_end = quantize_seconds(parsed.t_end)
        else:
            summary = read_summary(log)
            if topics.INITIAL_POSE not in summary.topics:
                raise RunError(f'{log}: no {topics.INITIAL_POSE} (convert it with --model so '
                               'that the first landmark gives the starting pose)')
            _, x0, y0, _ = _first_initial_pose(log, bundle.frame)
            t_end = quantize_seconds(summary.end_ns * 1e-9)
        check_start_in_model_area(projector_factory(bundle)(), x0, y0, fusion_config_of(bundle))
        if log.suffix == '.mcap':
            return log, t_end
        mcap = workdir / (log.stem + '.mcap')
        convert(log, mcap, datum=bundle.frame, datum_source='model', parsed=parsed)
        return mcap, t_end
    except (McapFormatError, OSError) as exc:
        raise RunError(f'{log}: {exc}') from None
    except ValueError as exc:  # LogfileError (names the file), no landmark, another building
        raise RunError(str(exc)) from None


def _first_initial_pose(mcap: Path, frame) -> tuple[float, float, float, int]:
    """(t, x, y, floor) of the MCAP's first /initialpose, decoded as kalman_fusion does."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message

    from ipin_loc_nodes import conversions
    from ipin_loc_nodes.mcap_ros2 import iter_raw_messages

    for _, _, data in iter_raw_messages(mcap, topics=[topics.INITIAL_POSE]):
        return conversions.initial_pose_from_msg(
            deserialize_message(data, PoseWithCovarianceStamped), frame)
    raise ValueError(f'{mcap}: no {topics.INITIAL_POSE} message')


def _ready(status_by_node: dict[str, dict[str, str]], need: dict[str, tuple[str, int]]) -> list:
    """Nodes whose publisher is not yet matched by every subscriber it must have."""
    waiting = []
    for node, (topic, count) in need.items():
        values = status_by_node.get(f'ipin_loc/{node}')
        if values is None or int(values.get(f'matched {topic}', 0)) < count:
            waiting.append(node)
    return waiting


def run_streaming(args, bundle) -> StreamResult:
    """Run one log through the graph; args as `ipin-loc run` parses them. Without
    --domain-id the graph gets a domain id no other ipin-loc graph here holds (domain_lease)."""
    from ipin_loc_nodes.domain_lease import DomainBusyError, lease_domain

    if args.domain_id is not None:
        return _run_streaming(args, bundle, args.domain_id)
    try:
        lease = lease_domain()
    except DomainBusyError as exc:
        raise RunError(str(exc)) from None
    with lease:
        return _run_streaming(args, bundle, lease.id)


def _run_streaming(args, bundle, domain_id: int) -> StreamResult:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from std_msgs.msg import Header

    from ipin_loc_msgs_py import qos
    from ipin_loc_nodes import conversions
    from ipin_loc_nodes.core.estimates import Estimates, write_est_csv
    from ipin_loc_nodes.graph import Graph
    from ipin_loc_nodes.node_common import diagnostic_values, new_executor, spin
    from ipin_loc_nodes.player import PlayError, PlayOptions, play

    from ipin_loc_nodes.core.pipeline import fusion_config_of

    fusion_config = fusion_config_of(bundle)
    floors = fusion_config.floor
    period = fusion_config.output_period_s
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    workdir = tempfile.TemporaryDirectory(prefix='ipin-loc-run-')
    mcap, t_end = _prepare_input(args.log, bundle, Path(workdir.name))

    wall0 = time.monotonic()
    show = getattr(args, 'progress', True)

    def say(text: str) -> None:
        if show:
            print(f'[run] {text}', file=sys.stderr, flush=True)

    out_stream = open(os.devnull, 'w') if args.quiet else sys.stderr
    graph = Graph(args.model, args.params, out=out_stream,
                  overrides={'kalman_fusion': {'lag': float(args.lag)}})
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    node = rclpy.create_node('ipin_loc_run', context=context)
    rows: list[Row] = []
    fused: list[Row] = []
    t0: list[float] = []
    status: dict[str, dict[str, str]] = {}

    def to_row(msg) -> Row:
        t, x, y, z, floor, _ = conversions.map_pose_from_msg(msg, floors)
        return Row(t, x, y, z, floor)

    node.create_subscription(PoseWithCovarianceStamped, topics.PROJECTED_POSE,
                             lambda m: rows.append(to_row(m)), qos.STREAM)
    if args.stages:
        node.create_subscription(PoseWithCovarianceStamped, topics.FUSED_POSE,
                                 lambda m: fused.append(to_row(m)), qos.STREAM)
    node.create_subscription(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                             lambda m: t0.append(conversions.stamp_of(m)), qos.LATCHED)
    node.create_subscription(
        DiagnosticArray, topics.DIAGNOSTICS,
        lambda m: status.update({s.name: diagnostic_values(s) for s in m.status}),
        qos.DIAGNOSTICS)
    recorder = None
    if args.record:
        from ipin_loc_nodes.recorder import PoseRecorder

        recorder = PoseRecorder(node, args.record)
    end_pub = node.create_publisher(Header, topics.END_OF_LOG, qos.LATCHED)
    executor = new_executor('events', context)
    executor.add_node(node)
    spinner = threading.Thread(target=spin, args=(executor,), daemon=True)
    spinner.start()
    deadline = wall0 + (args.timeout if args.timeout else 1e9)
    stop = threading.Event()
    extra = 1 if recorder else 0
    need = {'imu_windower': (topics.IMU_WINDOWS, 1),
            'deep_pdr': (topics.PDR_POSE, 1 + extra),
            'wifi_locator': (topics.WIFI_POSE, 1 + extra),
            'kalman_fusion': (topics.FUSED_POSE, 1 + extra + bool(args.stages)),
            'projection': (topics.PROJECTED_POSE, 1 + extra)}
    try:
        say(f'starting the five nodes on ROS_DOMAIN_ID {domain_id} (torch and the model load '
            'in each: a few seconds)')
        graph.start()

        def check(what: str) -> None:
            dead = graph.dead()
            if dead:
                stop.set()
                names = ', '.join(f'{n} (exit {rc})' for n, rc in dead.items())
                raise RunError(f'node died {what}: {names}' + _last_lines(graph, dead))
            if error := _node_error(status):
                stop.set()
                raise RunError(error)
            if time.monotonic() > deadline:
                stop.set()
                raise RunError(f'timeout ({args.timeout:g} s) {what}')

        ready_by = time.monotonic() + READY_TIMEOUT_S
        while waiting := _ready(status, need):
            check('at start-up')
            if time.monotonic() > ready_by:
                raise RunError(f'graph not ready after {READY_TIMEOUT_S:g} s: {waiting}')
            time.sleep(0.1)
        start_wall = time.monotonic() - wall0
        say(f'graph ready after {start_wall:.1f} s; playing {args.log.name} '
            f'{"as fast as the graph takes it" if args.rate is None else f"at x{args.rate:g}"}')

        watchdog = threading.Thread(target=_watch, args=(graph, status, stop), daemon=True)
        watchdog.start()
        options = PlayOptions(rate=args.rate or 1.0, max_speed=args.rate is None,
                              wait_for_subscribers=(topics.IMU, topics.MAGNETIC_FIELD,
                                                    topics.WIFI), wait_timeout=30.0,
                              progress=show)
        play0 = time.monotonic()
        try:
            stats = play(mcap, options, node=node, stop=stop, progress_stream=sys.stderr)
        except PlayError as exc:
            raise RunError(f'player: {exc}') from None
        check('while playing')
        if stats.interrupted:
            raise RunError('player interrupted')
        if stats.unacked_topics:
            raise RunError(f'player: no acknowledgement on {stats.unacked_topics}')
        play_wall = time.monotonic() - play0
        msg = Header(frame_id=topics.MAP_FRAME)
        msg.stamp = conversions.header(t_end, topics.MAP_FRAME).stamp
        end_pub.publish(msg)

        if not t0:
            raise RunError(f'no {topics.INITIAL_POSE} received: the log needs a first landmark')
        say(f'played {stats.messages} messages in {play_wall:.1f} s; {len(rows)} rows so far, '
            'waiting for the fusion to apply the end of the log')
        # The fusion says when /end_of_log was applied, and how many rows it sent in all.
        fusion_status: dict[str, str] = {}
        last_count, last_change = -1, time.monotonic()
        while True:
            fusion_status = status.get('ipin_loc/kalman_fusion', {})
            n_rows = (int(fusion_status.get(f'published {topics.FUSED_POSE}', 0))
                      if fusion_status.get('end of log') else None)
            if n_rows is not None and len(rows) >= n_rows:
                break
            check(f'with {len(rows)} rows')
            if len(rows) != last_count:
                last_count, last_change = len(rows), time.monotonic()
            elif time.monotonic() - last_change > args.lag + STALL_S:
                raise RunError(f'graph stalled: {len(rows)} rows, no new one for '
                               f'{args.lag + STALL_S:g} s (fusion: end of log '
                               f'{"applied" if n_rows is not None else "not applied"})')
            time.sleep(0.02)
        wall = time.monotonic() - play0
        time.sleep(0.2)  # a surplus row would be a bug: give it a moment to show
        if len(rows) != n_rows:
            raise RunError(f'{len(rows)} rows, the fusion published {n_rows}')
        grid = expected_rows(t0[0], t_end, period)
        if not grid - 2 <= n_rows <= grid:
            raise RunError(f'{n_rows} rows, but the 0.5 s grid from t0 to the log end has {grid}')
    finally:
        stop.set()
        if recorder is not None:
            recorder.close()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
        graph.stop()
        workdir.cleanup()
        if out_stream is not sys.stderr:
            out_stream.close()

    write_est_csv(args.out, Estimates.from_poses(sorted(rows, key=lambda r: r.t), bundle.frame))
    if args.stages:
        from ipin_loc_nodes.commands.run import fused_path

        write_est_csv(fused_path(args.out), Estimates.from_poses(sorted(fused, key=lambda r: r.t),
                                                                 bundle.frame))
    return StreamResult(out=args.out, rows=len(rows), log_s=stats.log_duration_s, wall_s=wall,
                        play_wall_s=play_wall, start_wall_s=start_wall, domain_id=domain_id,
                        recorded=recorder.counts if recorder else {})


def _watch(graph, status: dict, stop: threading.Event) -> None:
    """Stop the player as soon as a node dies or reports an error, so the run fails fast."""
    while not stop.wait(0.2):
        if graph.dead() or _node_error(status):
            stop.set()


def _node_error(status: dict[str, dict[str, str]]) -> str:
    """The first error a node reports on /diagnostics, as '<node>: <reason>' ('' if none)."""
    for name, values in list(status.items()):
        if values.get('error'):
            return f'{name.removeprefix("ipin_loc/")}: {values["error"]}'
    return ''


def _last_lines(graph, dead: dict[str, int], n: int = 5) -> str:
    lines = []
    for name in dead:
        graph.nodes[name].join_output(1.0)
        lines += [f'\n  [{name}] {line}' for line in graph.nodes[name].lines[-n:]]
    return ''.join(lines)
