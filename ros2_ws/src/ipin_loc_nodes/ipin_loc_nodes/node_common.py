"""What every ipin-loc node shares: config parameters, diagnostics, throttled warnings, main().

Nodes stay thin: parameters are read once into the frozen config dataclass the core expects,
every message is counted (received, published, dropped by reason), and start-up failures end the
process with one clear line and a non-zero exit status instead of a traceback.
"""

from __future__ import annotations

import dataclasses
import io
import math
import sys
import time
import typing
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ipin_loc_msgs_py import qos, topics

# Seconds between two log lines for the same drop reason.
WARN_THROTTLE_S = 5.0
DIAGNOSTICS_PERIOD_S = 1.0
HARDWARE_ID = 'ipin-loc'


class StartupError(RuntimeError):
    """A node cannot start (missing or invalid model / parameter file): one line for the user."""


def relative(topic: str) -> str:
    """Topic names are used relative so that a node namespace (`-r __ns:=/x`) moves them."""
    return topic.lstrip('/')


# ----------------------------------------------------------------------------- parameters


def declare_config(node: Node, config_cls: type, defaults: object | None = None,
                   descriptions: Mapping[str, str] | None = None, prefix: str = '') -> object:
    """Declare one parameter per field of the frozen dataclass `config_cls` and build it.

    Defaults come from `defaults` (an instance, e.g. the config stored in a model bundle) or
    the dataclass defaults. Descriptions come from `descriptions` or the field metadata
    ('description'). Values are coerced to the field's type, so `1` in a YAML file is accepted
    for a float field.
    """
    descriptions = dict(descriptions or {})
    base = defaults if defaults is not None else config_cls()
    hints = typing.get_type_hints(config_cls)
    values = {}
    for field in dataclasses.fields(config_cls):
        if not field.init:
            continue
        default = getattr(base, field.name)
        if dataclasses.is_dataclass(default) or isinstance(default, (dict, np.ndarray)):
            values[field.name] = default  # nested settings stay as the bundle has them
            continue
        text = descriptions.get(field.name) or field.metadata.get('description', field.name)
        name = prefix + field.name
        param_default = list(default) if isinstance(default, tuple) else default
        node.declare_parameter(name, param_default,
                               ParameterDescriptor(description=text, dynamic_typing=True))
        raw = node.get_parameter(name).value
        try:
            values[field.name] = _coerce(raw, hints.get(field.name, type(default)), default)
        except (TypeError, ValueError) as exc:
            raise StartupError(f'parameter {name!r}: {exc}') from None
    try:
        return config_cls(**values)
    except (TypeError, ValueError) as exc:
        raise StartupError(f'invalid {config_cls.__name__} parameters: {exc}') from None


def _coerce(value, hint, default):
    if value is None:
        return default
    if hint is float or isinstance(default, float) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f'expected a number, got {value!r}')
        return float(value)
    if hint is bool or isinstance(default, bool):
        if not isinstance(value, bool):
            raise TypeError(f'expected true or false, got {value!r}')
        return value
    if hint is int or isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f'expected an integer, got {value!r}')
        return value
    if isinstance(default, tuple):
        return tuple(value)
    return value


def declare(node: Node, name: str, default, description: str):
    """Declare one plain parameter with a description; its value, of the default's type."""
    node.declare_parameter(name, default,
                           ParameterDescriptor(description=description, dynamic_typing=True))
    try:
        return _coerce(node.get_parameter(name).value, type(default), default)
    except (TypeError, ValueError) as exc:
        raise StartupError(f'parameter {name!r}: {exc}') from None


def load_model_bundle(node: Node, required: bool = True):
    """The `model_dir` parameter -> loaded bundle (None when optional and unset); a missing or
    bad one is a StartupError naming the file."""
    from ipin_loc_nodes.core.model_bundle import BundleError, load_bundle

    model_dir = declare(node, 'model_dir', '', 'Trained model directory (ipin-loc train output).')
    if not model_dir:
        if not required:
            return None
        raise StartupError('parameter model_dir is not set (pass -p model_dir:=MODEL_DIR)')
    if not Path(model_dir).is_dir():
        raise StartupError(f'model directory not found: {model_dir}')
    try:
        return load_bundle(model_dir)
    except BundleError as exc:
        raise StartupError(str(exc)) from None
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise StartupError(f'cannot load model {model_dir}: {exc}') from None


# ----------------------------------------------------------------------------- diagnostics


class NodeDiagnostics:
    """Counters of one node, published as diagnostic_msgs/DiagnosticArray on /diagnostics.

    received/published per topic, dropped per reason, and for every input: the last header stamp
    (log time) and the wall-clock silence since its last message; an input silent for more than
    `stale_after_s` while the node has seen data is reported stale (level WARN). A node that
    cannot do its job with the input it has (`error`, e.g. a start pose the model does not
    cover) reports level ERROR with that reason as the message, under the key 'error'.
    """

    def __init__(self, node: Node, inputs: Iterable[str], stale_after_s: float = 5.0) -> None:
        self._node = node
        self.inputs = tuple(inputs)
        self.stale_after_s = stale_after_s
        self.received: Counter[str] = Counter()
        self.published: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.last_stamp: dict[str, float] = {}
        self.last_rx: dict[str, float] = {}
        self.extra: dict[str, Callable[[], object]] = {}
        self.error = ''
        self._publishers: dict[str, object] = {}
        self._warned_at: dict[str, float] = {}
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        # Steady clock: diagnostics keep flowing with use_sim_time and no /clock.
        self._timer = node.create_timer(DIAGNOSTICS_PERIOD_S, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def watch_publisher(self, topic: str, publisher) -> None:
        """Report the publisher's matched subscriber count (the runner waits on it)."""
        self._publishers[topic] = publisher

    def got(self, topic: str, stamp: float | None = None) -> None:
        self.received[topic] += 1
        self.last_rx[topic] = time.monotonic()
        if stamp is not None and math.isfinite(stamp):
            self.last_stamp[topic] = stamp

    def sent(self, topic: str, n: int = 1) -> None:
        self.published[topic] += n

    def drop(self, reason: str, detail: str = '') -> None:
        """Count a dropped input and log it, at most once per WARN_THROTTLE_S per reason."""
        self.dropped[reason] += 1
        now = time.monotonic()
        if now - self._warned_at.get(reason, -math.inf) >= WARN_THROTTLE_S:
            self._warned_at[reason] = now
            n = self.dropped[reason]
            self._node.get_logger().warning(f'dropped ({reason}, {n} so far): {detail}')

    def stale_inputs(self, now: float | None = None) -> list[str]:
        if not self.last_rx:
            return []
        now = time.monotonic() if now is None else now
        first = min(self.last_rx.values())
        return [t for t in self.inputs
                if now - self.last_rx.get(t, first) > self.stale_after_s]

    def status(self) -> DiagnosticStatus:
        now = time.monotonic()
        values = [KeyValue(key=f'received {t}', value=str(n)) for t, n in self.received.items()]
        values += [KeyValue(key=f'published {t}', value=str(n)) for t, n in self.published.items()]
        values += [KeyValue(key=f'dropped {r}', value=str(n)) for r, n in self.dropped.items()]
        values.append(KeyValue(key='dropped total', value=str(sum(self.dropped.values()))))
        for t in self.inputs:
            if t in self.last_stamp:
                values.append(KeyValue(key=f'last stamp {t}', value=f'{self.last_stamp[t]:.3f}'))
            if t in self.last_rx:
                values.append(KeyValue(key=f'silence_s {t}', value=f'{now - self.last_rx[t]:.2f}'))
        for t, pub in self._publishers.items():
            values.append(KeyValue(key=f'matched {t}', value=str(pub.get_subscription_count())))
        for key, fn in self.extra.items():
            values.append(KeyValue(key=key, value=str(fn())))
        stale = self.stale_inputs(now)
        level = DiagnosticStatus.WARN if stale else DiagnosticStatus.OK
        message = f'stale input: {", ".join(stale)}' if stale else 'ok'
        values.append(KeyValue(key='stale', value=','.join(stale)))
        if self.error:
            level, message = DiagnosticStatus.ERROR, self.error
            values.append(KeyValue(key='error', value=self.error))
        return DiagnosticStatus(level=level, name=f'ipin_loc/{self._node.get_name()}',
                                message=message, hardware_id=HARDWARE_ID, values=values)

    def publish(self) -> None:
        msg = DiagnosticArray(status=[self.status()])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    """DiagnosticStatus.values as a dict (for the runner and tests)."""
    return {kv.key: kv.value for kv in status.values}


# ----------------------------------------------------------------------------- main()


def run_node(node_cls: type[Node], args: list[str] | None = None) -> int:
    """The main() of ros2/demos, plus a clean exit on start-up errors."""
    try:
        rclpy.init(args=args)
    except Exception as exc:  # rcl raises a bare RCLError for a bad --params-file
        reason = _rcl_reason(exc, args)
        print(f'{_node_name(node_cls)}: cannot start: {reason}', file=sys.stderr)
        return 2
    node = None
    try:
        node = node_cls()
        executor = make_executor(node)
        node.get_logger().info('ready')  # start-up (imports, model) is done
        spin(executor)
    except StartupError as exc:
        print(f'{_node_name(node_cls)}: cannot start: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


EXECUTORS = ('events', 'single')
# spin() of the Jazzy EventsExecutor (rclpy 7.1) busy-loops and never fires timers; spin_once
# with a timeout serves subscriptions and timers alike, so both executors are driven this way.
SPIN_ONCE_TIMEOUT_S = 0.5


def new_executor(kind: str, context=None):
    """'events': rclpy's C++ EventsExecutor, 3-7x less CPU per message than the Python
    SingleThreadedExecutor, which rebuilds its wait set in Python for every callback
    (benchmarks/bench_executor.py); it also serves callbacks in arrival order. 'single': the
    SingleThreadedExecutor."""
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        raise StartupError(f'executor {kind!r}: expected one of {", ".join(EXECUTORS)}')
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        raise StartupError('this rclpy has no EventsExecutor: pass -p executor:=single') from None
    try:
        return EventsExecutor(context=context)
    except io.UnsupportedOperation:  # it enables faulthandler on a stderr without a file
        return SingleThreadedExecutor(context=context)  # descriptor (pytest's capture)


def make_executor(node: Node):
    """The executor named by the node's `executor` parameter, with the node added."""
    kind = declare(node, 'executor', 'events', "Executor: 'events' (rclpy's C++ "
                   "EventsExecutor, lighter per message) or 'single' (SingleThreadedExecutor).")
    executor = new_executor(kind, node.context)
    executor.add_node(node)
    return executor


def spin(executor) -> None:
    """Serve callbacks until the executor's context shuts down (Ctrl-C, SIGTERM, shutdown());
    what spin_once raises because the context went down under it ends the loop quietly."""
    try:
        while executor.context.ok():
            executor.spin_once(timeout_sec=SPIN_ONCE_TIMEOUT_S)
    except ExternalShutdownException:
        pass
    except Exception:
        if executor.context.ok():  # a real error, not the shutdown
            raise


def _node_name(node_cls: type) -> str:
    return ''.join('_' + c.lower() if c.isupper() else c for c in node_cls.__name__).lstrip('_')


def _rcl_reason(exc: Exception, args: list[str] | None) -> str:
    argv = sys.argv if args is None else args
    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']
    missing = [f for f in files if not Path(f).is_file()]
    if missing:
        return f'parameter file not found: {missing[0]}'
    if files:
        return f'invalid parameter file {files[0]}: {str(exc).splitlines()[0]}'
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
