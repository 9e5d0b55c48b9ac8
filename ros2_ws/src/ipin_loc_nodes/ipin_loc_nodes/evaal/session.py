"""`ipin-loc evaal`: the node graph against an EvaalAPI server, online or offline.

The EvaalAPI is a source like the player: each chunk of lines becomes the very messages the
converter writes (bag.converter.ChunkConverter), published on /imu, /magnetic_field,
/pressure and /wifi; the initial position from `state` goes out as /initialpose, stamped at
the first line (the trial's start). The graph, the runner's own node and the checks that end
a run are those of `ipin-loc run` (ProcessGraph, runtime.listener.RunListener,
runtime.runner.RunChecks).

Online, the estimate sent for trial time T is causal: it is the graph's /projected_pose at
the last output grid time g the graph can reach from the lines stamped before T, carried on
to T with the last step's velocity (`extrapolate`; the row itself when g = T). The second
call's horizon puts every later T just after an IMU window end (`aligned_horizon`: window end
+ 0.08 s, when the lines before T close that window), so g is the newest row the data can
give: at most the fusion grid's offset from the window grid (+ 0.08 s) before T.
Which g that is follows from the data, not from waiting: a window ending at e is closed by the
first IMU sample at or after e (core.windows.last_closed_window_end over the stamps published),
the fusion emits every grid time up to the last PDR pose, and its reorder buffer (replay mode)
waits for nothing else: after each chunk the source's stream mark says every sensor topic is
complete before the chunk's end, and a pending WiFi fix comes from wifi_locator. The client
waits for that row, then asks for the next chunk; only when a row never comes (a window skipped
for a gap in the data) does it go on after STALL_S, counted as `late`.
Offline, every line goes through the graph at once, the rows (those `run` writes) are POSTed.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy._rclpy_pybind11 import RCLError
from sensor_msgs.msg import FluidPressure, Imu, MagneticField
from std_msgs.msg import String

from ipin_loc_msgs_py import qos, topics
from ipin_loc_msgs_py.stamps import quantize_seconds, seconds_to_ns
from ipin_loc_msgs_py.stream_marks import StreamMark

from ipin_loc_nodes.bag.converter import ChunkConverter
from ipin_loc_nodes.core.projection import check_start_in_model_area
from ipin_loc_nodes.core.types import MapPose
from ipin_loc_nodes.core.windows import last_closed_window_end
from ipin_loc_nodes.data.estimates import Estimates, write_est_csv
from ipin_loc_nodes.data.getsensordata import split_lines
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.evaal.causal import aligned_horizon, extrapolate, last_grid_time
from ipin_loc_nodes.evaal.client import EvaalClient, EvaalError, Finished
from ipin_loc_nodes.evaal.protocol import Position, line_timestamp, next_slack
from ipin_loc_nodes.runtime.domain_lease import DomainBusyError, lease_domain
from ipin_loc_nodes.runtime.listener import RunListener
from ipin_loc_nodes.runtime.process_graph import ProcessGraph
from ipin_loc_nodes.runtime.runner import Phone, RunChecks, RunError

STALL_S = 5.0  # wall seconds to wait for a row the data says must come
PUBLISH_STALL_S = 60.0
MESSAGE_TYPES = {topics.IMU: Imu, topics.MAGNETIC_FIELD: MagneticField,
                 topics.PRESSURE: FluidPressure, topics.WIFI: String}


@dataclass
class EvaalResult:
    trial: str
    mode: str
    estimates: list[tuple[float, MapPose]] = field(default_factory=list)
    log_s: float = 0.0
    wall_s: float = 0.0
    min_slack_s: float = math.inf
    retries: int = 0
    too_fast: int = 0
    late: int = 0
    lines_skipped: int = 0
    timed_out: bool = False
    max_input_stamp: list[float] = field(default_factory=list)  # per estimate: the newest
    # stamp published before it was computed (causality: always < its trial time)

    @property
    def real_time_factor(self) -> float:
        return self.log_s / self.wall_s if self.wall_s > 0 else math.inf

    def summary(self) -> str:
        slack = (f'{self.min_slack_s:.2f} s' if math.isfinite(self.min_slack_s) else 'n/a')
        return (f'ipin-loc evaal: trial {self.trial} ({self.mode}): {len(self.estimates)} '
                f'estimates sent; {self.log_s:.1f} s of log in {self.wall_s:.1f} s wall '
                f'(real-time factor {self.real_time_factor:.1f}); minimum remaining slack '
                f'{slack}; {self.retries} retries, {self.too_fast} too-fast waits, '
                f'{self.late} late rows; {self.lines_skipped} lines skipped')


class _Source:
    """The EvaalAPI source's publishers on the listener's node, and what it has sent."""

    def __init__(self, listener: RunListener, stop: threading.Event) -> None:
        node = listener.node
        self.node = node
        self.stop = stop
        self.pubs = {t: node.create_publisher(cls, t, qos.STREAM)
                     for t, cls in MESSAGE_TYPES.items()}
        self.initial = node.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                                             qos.LATCHED)
        self.marks = node.create_publisher(String, topics.STREAM_MARKS, qos.MARKS)
        self.converter = ChunkConverter('evaal')
        self.max_stamp = -math.inf

    def wait_for_subscribers(self, check) -> None:
        deadline = time.monotonic() + 30.0
        needed = (topics.IMU, topics.MAGNETIC_FIELD, topics.PRESSURE, topics.WIFI)
        while any(self.pubs[t].get_subscription_count() == 0 for t in needed):
            check('at start-up')
            if time.monotonic() > deadline:
                raise RunError('graph not subscribed to the sensor topics after 30 s')
            time.sleep(0.05)
        while self.initial.get_subscription_count() == 0 or \
                self.marks.get_subscription_count() == 0:
            check('at start-up')
            time.sleep(0.05)

    def _publish(self, pub, data: bytes) -> None:
        first_fail = None
        while True:  # a full KEEP_ALL reader queue makes rmw refuse the sample: try again
            try:
                pub.publish(data)
                return
            except RCLError:
                if self.stop.is_set():
                    raise RunError('stopped while publishing') from None
                first_fail = first_fail or time.monotonic()
                if time.monotonic() - first_fail > PUBLISH_STALL_S:
                    raise RunError(f'{pub.topic_name}: the graph took no message for '
                                   f'{PUBLISH_STALL_S:g} s') from None
                time.sleep(0.001)

    def publish_initial(self, t: float, position: Position, model: Model) -> None:
        self._publish(self.initial, self.converter.initial_pose(
            t, position.lat, position.lon, position.floor, model.frame))

    def publish_lines(self, lines: list[str], before: float | None = None,
                      final: bool = False) -> None:
        """One chunk's messages, then the stream mark that says what is complete: every
        topic up to `before` (the chunk's end; an accelerometer sample the converter still
        holds comes later), or, `final`, every topic ended."""
        for ns, topic, data in self.converter.feed(lines, final=final):
            self._publish(self.pubs[topic], data)
            self.max_stamp = max(self.max_stamp, ns * 1e-9)
        counts = dict(self.converter.counts)
        if final:
            mark = StreamMark.ended(counts)
        else:
            before_ns = seconds_to_ns(before)
            next_ns = dict.fromkeys(counts, before_ns)
            held = self.converter.first_held
            if held is not None:
                next_ns[topics.IMU] = min(before_ns, seconds_to_ns(held))
            mark = StreamMark(counts, next_ns)
        self._publish(self.marks, String(data=mark.to_json()))

    def window_reached(self, model: Model) -> float | None:
        """The end of the last IMU window the windower has closed on what went out."""
        first, last = self.converter.first_stamp, self.converter.last_stamp
        if topics.IMU not in last or topics.MAGNETIC_FIELD not in last:
            return None
        return last_closed_window_end(model.window, first[topics.IMU],
                                      first[topics.MAGNETIC_FIELD], last[topics.IMU],
                                      last[topics.MAGNETIC_FIELD])


def _lines(body: str) -> list[str]:
    return [line for line in split_lines(body) if line.strip()]  # as a log file's lines


def _first_stamp(lines: list[str]) -> float:
    for line in lines:
        t = line_timestamp(line)
        if t is not None:
            return t
    raise EvaalError('the first chunk has no timestamped line')


class EvaalSession:
    """One trial: the client, the graph, the source; `run()` returns an EvaalResult."""

    def __init__(self, args, model: Model, domain_id: int) -> None:
        self.args = args
        self.model = model
        self.domain_id = domain_id
        self.client = EvaalClient(args.server, args.trial)
        self.result = EvaalResult(trial=args.trial,
                                  mode='offline' if args.offline else 'online')
        self.hook = getattr(args, 'before_request', None)  # tests: called before each call
        self._stalled_at = -1  # rows received when a wait for a row last gave up

    def say(self, text: str) -> None:
        if not self.args.quiet:
            print(f'[evaal] {text}', file=sys.stderr, flush=True)

    def run(self) -> EvaalResult:
        state = self.client.state()
        if not state.not_started:
            raise EvaalError(f'trial {self.args.trial} is not "not started" (state '
                             f'{state.to_line()}); reload it or use another trial')
        if state.offline != bool(self.args.offline):
            raise EvaalError(f'trial {self.args.trial} is '
                             f'{"offline" if state.offline else "online"}; '
                             f'{"drop" if state.offline is False else "add"} --offline')
        initial = state.position
        x0, y0 = self.model.frame.to_enu(initial.lat, initial.lon)
        try:
            check_start_in_model_area(self.model.path_projector(), float(x0), float(y0),
                                      self.model.fusion)
        except ValueError as exc:
            raise RunError(str(exc)) from None
        self.V, self.S = state.V, state.S
        os.environ['ROS_DOMAIN_ID'] = str(self.domain_id)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        node_output = open(os.devnull, 'w') if self.args.quiet else sys.stderr
        # The source is this process, on this host: lossless replay QoS, as `ipin-loc run`,
        # and the fusion in replay mode: it waits for its inputs on the source's stream marks
        # (in-band), never on the wall clock (no `lag`).
        graph = ProcessGraph(self.args.model, None, out=node_output,
                             overrides={'kalman_fusion': {'wait_for_marks': True}},
                             qos_mode=qos.REPLAY)
        listener = RunListener(self.model.frame, False, self.args.record)
        stop = threading.Event()
        run_args = SimpleNamespace(timeout=None, record=self.args.record, stages=False)
        self.phone = Phone(Path(self.args.trial), Path(self.args.out or '-'), listener=listener)
        self.run_checks = RunChecks(run_args, self.model, [self.phone], [graph], stop)
        try:
            self.say(f'starting the graph on ROS_DOMAIN_ID {self.domain_id}')
            graph.start()
            self.run_checks.wait_until_ready()
            source = _Source(listener, stop)
            source.wait_for_subscribers(self.run_checks.check)
            self.say(f'graph ready; trial {self.args.trial} ({self.result.mode}), initial '
                     f'position {initial.to_text()}')
            if self.args.offline:
                self._offline(listener, source, initial)
            else:
                self._online(listener, source, initial)
        finally:
            stop.set()
            listener.close()
            graph.stop()
            self.client.close()
            if node_output is not sys.stderr:
                node_output.close()
        self.result.retries = self.client.retried
        self.result.too_fast = self.client.too_fast
        self.result.lines_skipped = sum(source.converter.parser.skipped.values())
        if self.args.out:
            poses = [pose for _, pose in self.result.estimates]
            write_est_csv(self.args.out, Estimates.from_poses(poses, self.model.frame))
        return self.result

    def _position(self, pose: MapPose) -> Position:
        lat, lon = self.model.frame.to_wgs84(pose.x, pose.y)
        return Position(float(lon), float(lat), int(pose.floor))

    def _online(self, listener: RunListener, source: _Source, initial: Position) -> None:
        period = self.model.fusion.output_period_s
        stride = self.model.window.stride_s
        slack = self.S
        wall0 = time.monotonic()
        last_call, last_h = None, None
        position, pose, t, t0 = None, None, None, None
        k = 0
        while True:
            if self.hook:
                self.hook(k, t)
            # the first call learns t0; the second is aligned (causal.aligned_horizon)
            horizon = self.args.horizon if k != 1 else aligned_horizon(t, stride)
            if self.args.rate is not None and t is not None:  # paced by the trial time
                delay = wall0 + (t - t0) / self.args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            now = time.monotonic()
            if last_call is not None:
                slack = next_slack(slack, self.V, self.S, last_h, now - last_call)
                self.result.min_slack_s = min(self.result.min_slack_s, slack)
            last_call, last_h = now, horizon
            answer = self.client.nextdata(position, horizon)
            timed_out = isinstance(answer, Finished) and answer.timed_out
            if position is not None and not timed_out:  # the server has recorded it
                self.result.estimates.append((t, pose))
            if isinstance(answer, Finished):
                self.result.timed_out = timed_out
                break
            lines = _lines(answer)
            if t is None:  # the first call started the trial at its first line
                t0 = quantize_seconds(_first_stamp(lines))
                t = t0
                source.publish_initial(t0, initial, self.model)
                self.result.estimates.append((t0, self._pose_of(initial, t0)))
                wall0 = time.monotonic()
            t = quantize_seconds(t + horizon)
            source.publish_lines(lines, before=t)
            k += 1
            pose = self._causal_estimate(listener, source, t0, t, period)
            self.result.max_input_stamp.append(source.max_stamp)
            position = self._position(pose)
            if k % 120 == 0:
                self.say(f'trial time {t - t0:.1f} s, {len(listener.rows)} rows, '
                         f'slack {slack:.2f} s')
        self.result.log_s = (t - t0) if t is not None else 0.0
        self.result.wall_s = time.monotonic() - wall0
        if self.result.timed_out:
            raise EvaalTimeout(f'trial {self.args.trial} ended by timeout at trial time '
                               f'{self.result.log_s:.1f} s (slower than real time by more '
                               f'than the slack S = {self.S:g} s)')

    def _pose_of(self, position: Position, t: float) -> MapPose:
        x, y = self.model.frame.to_enu(position.lat, position.lon)
        return MapPose(t, float(x), float(y), position.floor)

    def _causal_estimate(self, listener: RunListener, source: _Source, t0: float, t: float,
                         period: float) -> MapPose:
        """The projected pose at the last grid time reachable from the lines before t,
        carried on to t."""
        rows = listener.rows
        reached = source.window_reached(self.model)
        grid = None if reached is None else last_grid_time(t0, period, reached)
        # After a row that never came, wait again only once the graph has moved on.
        if grid is not None and len(rows) != self._stalled_at:
            deadline = time.monotonic() + STALL_S
            while not rows or rows[-1].t < grid - 1e-9:
                self.run_checks.check(f'waiting for the row at {grid:.3f}')
                if time.monotonic() > deadline:
                    self.result.late += 1
                    self._stalled_at = len(rows)
                    break
                time.sleep(0.0005)
        if not rows:  # nothing out of the graph yet: the initial position
            first = self.result.estimates[0][1]
            return MapPose(t, first.x, first.y, first.floor)
        return extrapolate(rows[-3:], t)  # the rows so far are all stamped before t

    def _offline(self, listener: RunListener, source: _Source, initial: Position) -> None:
        wall0 = time.monotonic()
        answer = self.client.nextdata_offline()
        if isinstance(answer, Finished):
            raise EvaalError(f'trial {self.args.trial}: 405 at the first offline call')
        lines = _lines(answer)
        t0 = quantize_seconds(_first_stamp(lines))
        source.publish_initial(t0, initial, self.model)
        source.publish_lines(lines, final=True)
        t_end = source.max_stamp
        listener.publish_end(t_end)
        n_rows = self.run_checks.wait_for_rows(self.phone)
        rows = sorted(listener.rows[:n_rows], key=lambda r: r.t)
        self.result.estimates = [(r.t, r) for r in rows]
        answer = self.client.post_estimates([(r.t, self._position(r)) for r in rows])
        self.say(f'estimates posted: {answer}')
        finish = self.client.nextdata_offline()
        if not isinstance(finish, Finished):
            raise EvaalError('the second offline call did not end the trial')
        self.result.timed_out = finish.timed_out
        self.result.min_slack_s = finish.state.rem
        self.result.log_s = t_end - t0
        self.result.wall_s = time.monotonic() - wall0
        if self.result.timed_out:
            raise EvaalTimeout(f'trial {self.args.trial}: estimates not in within the slack '
                               f'S = {self.S:g} s')


class EvaalTimeout(RuntimeError):
    """The trial ended by the server's timeout rule."""


def run_evaal(args, model: Model) -> EvaalResult:
    """One trial through a graph on a private ROS domain (leased like `ipin-loc run`'s)."""
    if getattr(args, 'domain_id', None) is not None:
        return EvaalSession(args, model, args.domain_id).run()
    try:
        lease = lease_domain()
    except DomainBusyError as exc:
        raise RunError(str(exc)) from None
    with lease:
        return EvaalSession(args, model, lease.id).run()

