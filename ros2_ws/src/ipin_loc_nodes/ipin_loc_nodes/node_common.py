"""What every ipin-loc node shares: parameters, QoS, publishing, the model, the executor, main().

Nodes stay thin: parameters are read once into the frozen config dataclass the core expects
(`declare_config`), typed and read-only (a change at run time would be ignored), with a range
where one applies; the QoS mode is the read-only `qos` parameter (`declare_qos`); every
publisher is a `GuardedPublisher`, whose publish never raises out of a callback; the model
bundle is resolved once (`load_model`), every message is counted
(`diagnostics.NodeDiagnostics`), and start-up failures end the process with one clear line
and a non-zero exit status instead of a traceback. Every node is a `GuardedNode`: an
exception in one of its callbacks (a message no decoder foresaw) is counted and logged as a
drop and the node goes on; while the context shuts down (the end of a run, SIGINT, SIGTERM),
what fails because of it is not reported at all, so a stop never logs FATAL or a traceback.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import signal
import sys
import threading
import typing
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # an rclpy before Jazzy: only the 'single' executor
    EventsExecutor = None

from ipin_loc_msgs_py import qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.diagnostics import NodeDiagnostics


class StartupError(RuntimeError):
    """A node cannot start (missing or invalid model / parameter file): one line for the user."""


class GuardedNode(Node):
    """A Node whose subscription and timer callbacks never end the process.

    An exception out of a callback is counted on /diagnostics ('callback_error', when the
    node has its NodeDiagnostics as `diag`; else logged, at most once per WARN period) and
    the node serves the next message. One raised because the context is shutting down (a
    publisher whose context is gone under a timer) is the end of the node, not an error: it
    is dropped without a word, as a KeyboardInterrupt then is (the spin loop ends on the
    context)."""

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        guarded = self._guarded_callback(callback, topic)
        return super().create_subscription(msg_type, topic, guarded, qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        guarded = self._guarded_callback(callback, 'timer')
        return super().create_timer(timer_period_sec, lambda: guarded(None), *args, **kwargs)

    def _guarded_callback(self, callback, what: str):
        def guarded(msg) -> None:
            try:
                callback() if msg is None else callback(msg)
            except KeyboardInterrupt:
                if self.context.ok():
                    raise
            except Exception as exc:
                if self.context.ok():
                    self._callback_failed(what, exc)
        return guarded

    def _callback_failed(self, what: str, exc: Exception) -> None:
        if os.environ.get('IPIN_LOC_DEBUG'):
            raise exc
        detail = f'{what}: {type(exc).__name__}: {str(exc)[:200]}'
        diag = getattr(self, 'diag', None)
        if diag is not None:
            diag.drop('callback_error', detail)
        else:
            self.get_logger().error(f'callback failed ({detail}); going on',
                                    throttle_duration_sec=5.0)


def relative(topic: str) -> str:
    """Topic names are used relative so that a node namespace (`-r __ns:=/x`) moves them."""
    return topic.lstrip('/')


# ----------------------------------------------------------------------------- parameters


Bounds = tuple[float, float]  # inclusive (low, high) of a numeric parameter

_PARAMETER_TYPES = ((bool, ParameterType.PARAMETER_BOOL), (int, ParameterType.PARAMETER_INTEGER),
                    (float, ParameterType.PARAMETER_DOUBLE), (str, ParameterType.PARAMETER_STRING))
_TYPE_NAMES = {ParameterType.PARAMETER_BOOL: 'true or false',
               ParameterType.PARAMETER_INTEGER: 'an integer',
               ParameterType.PARAMETER_DOUBLE: 'a floating-point number (write 1.0, not 1)',
               ParameterType.PARAMETER_STRING: 'a string'}
INT64_MAX = 2**63 - 1


def parameter_descriptor(name: str, default, description: str, bounds: Bounds | None = None,
                         read_only: bool = True) -> ParameterDescriptor:
    """A typed descriptor (the type of `default`), with a range for a number when `bounds` is
    given; read_only unless the node acts on a change at run time."""
    descriptor = ParameterDescriptor(name=name, description=description, read_only=read_only)
    kind = next((k for t, k in _PARAMETER_TYPES if type(default) is t), None)
    if kind is None:  # a list: its element type is the YAML's business
        descriptor.dynamic_typing = True
        return descriptor
    descriptor.type = kind
    if bounds is not None and kind == ParameterType.PARAMETER_DOUBLE:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None and kind == ParameterType.PARAMETER_INTEGER:
        descriptor.integer_range = [IntegerRange(
            from_value=int(bounds[0]), to_value=min(int(bounds[1]), INT64_MAX)
            if math.isfinite(bounds[1]) else INT64_MAX, step=1)]
    return descriptor


def declare(node: Node, name: str, default, description: str, bounds: Bounds | None = None,
            read_only: bool = True):
    """Declare one typed parameter (ROS checks its type and range: a bad value is a
    StartupError naming it); its value."""
    descriptor = parameter_descriptor(name, default, description, bounds, read_only)
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterTypeException:
        raise StartupError(f'parameter {name!r}: expected '
                           f'{_TYPE_NAMES.get(descriptor.type, "a list")}') from None
    except InvalidParameterValueException as exc:
        raise StartupError(f'parameter {name!r}: {exc}') from None
    return tuple(value) if isinstance(default, tuple) else value


def declare_config(node: Node, config_cls: type, defaults: object | None = None,
                   descriptions: Mapping[str, str] | None = None,
                   bounds: Mapping[str, Bounds] | None = None, prefix: str = '') -> object:
    """Declare one read-only parameter per field of the frozen dataclass `config_cls` (read
    once: the core never sees a later change) and build it.

    Defaults come from `defaults` (an instance, e.g. the config stored in a model bundle) or
    the dataclass defaults. Descriptions come from `descriptions` or the field metadata
    ('description'); `bounds` gives the range of a numeric field.
    """
    descriptions = dict(descriptions or {})
    bounds = dict(bounds or {})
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
        if isinstance(default, np.generic):  # a bundle's config may hold numpy scalars
            default = default.item()
        if hints.get(field.name) is float and type(default) is int:  # 500 in a manifest
            default = float(default)  # is still the float parameter the field declares
        values[field.name] = declare(node, prefix + field.name, default, text,
                                     bounds.get(field.name))
    try:
        return config_cls(**values)
    except (TypeError, ValueError) as exc:
        raise StartupError(f'invalid {config_cls.__name__} parameters: {exc}') from None


def declare_qos(node: Node) -> qos.GraphQoS:
    """The read-only `qos` parameter ('live' by default, 'replay' under `ipin-loc run`) -> the
    profiles of that mode (ipin_loc_msgs_py.qos)."""
    mode = declare(node, 'qos', qos.NODE_DEFAULT,
                   "QoS mode: 'live' (BEST_EFFORT sensor subscriptions, VOLATILE /initialpose, "
                   f"KEEP_LAST {qos.LIVE_DEPTH} outputs) or 'replay' (RELIABLE + KEEP_ALL, "
                   'lossless; what ipin-loc run uses).')
    try:
        return qos.profiles(mode)
    except ValueError as exc:
        raise StartupError(str(exc)) from None


def declare_stale_after(node: Node, default: float = 5.0, what: str = 'an input') -> float:
    """The `stale_after_s` parameter every node has."""
    return declare(node, 'stale_after_s', default, f'Wall seconds of silence after which {what} '
                   'is reported stale on /diagnostics.', bounds=(0.0, math.inf))


# ----------------------------------------------------------------------------- publishing

# Extra tries of a publish that failed in replay mode: a KEEP_ALL writer whose reader is full
# blocks ~100 ms and then fails; trying the same message again loses nothing for a reader that
# is only slow (../shared/notes/ros2-from-pypi.md). A live (KEEP_LAST) writer never blocks.
REPLAY_PUBLISH_RETRIES = 3


class GuardedPublisher:
    """A publisher whose publish() never raises out of a callback: a message that cannot go
    out (a full or stalled reader, RCLError 'cannot publish data') is counted on /diagnostics
    ('publish failed TOPIC') and the node goes on; sent messages are counted too."""

    def __init__(self, node: Node, msg_type, topic: str, qos_profile, diag: NodeDiagnostics,
                 retries: int = 0, watch: bool = False) -> None:
        self.context = node.context
        self.topic = topic
        self.retries = retries
        self.diag = diag
        # /tf and /diagnostics stay absolute (one tree per ROS graph); the rest moves with -r
        # __ns:=/x.
        name = topic if topic == topics.TF else relative(topic)
        self.publisher = node.create_publisher(msg_type, name, qos_profile)
        if watch:
            diag.watch_publisher(topic, self.publisher)

    def publish(self, msg) -> bool:
        """Publish msg (a message or serialized bytes); False when it could not go out."""
        for _ in range(self.retries + 1):
            try:
                self.publisher.publish(msg)
            except (RuntimeError, OSError) as exc:  # rclpy's RCLError is a RuntimeError
                if not self.context.ok():
                    return False  # shutting down: nothing to report, nobody to tell
                error = exc
                continue
            self.diag.sent(self.topic)
            return True
        self.diag.publish_failed(self.topic, f'{type(error).__name__}: {error} '
                                 f'({self.retries + 1} tries)')
        return False

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


def guarded_publisher(node: Node, msg_type, topic: str, profiles: qos.GraphQoS,
                      diag: NodeDiagnostics, watch: bool = False) -> GuardedPublisher:
    """A node's output on `topic` with the output QoS of its mode."""
    retries = REPLAY_PUBLISH_RETRIES if profiles.mode == qos.REPLAY else 0
    return GuardedPublisher(node, msg_type, topic, profiles.output, diag, retries, watch)


def load_model(node: Node, required: bool = True) -> Model | None:
    """The `model_dir` parameter -> the resolved model (None when optional and unset); a
    missing or bad one is a StartupError naming the file."""
    model_dir = declare(node, 'model_dir', '',
                        'Trained model directory (ipin-loc train output).')
    if not model_dir:
        if not required:
            return None
        raise StartupError('parameter model_dir is not set (pass -p model_dir:=MODEL_DIR)')
    if not Path(model_dir).is_dir():
        raise StartupError(f'model directory not found: {model_dir}')
    try:
        return Model.shared(model_dir)  # one read per process, however many nodes
    except BundleError as exc:
        raise StartupError(str(exc)) from None
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise StartupError(f'cannot load model {model_dir}: {exc}') from None


def tf_publisher(node: Node, diag: NodeDiagnostics) -> GuardedPublisher | None:
    """/tf where tf2_msgs is importable (a full ROS install); None otherwise (the recorder then
    writes /tf into recordings from the transforms on their own topics)."""
    if conversions.TFMessage is None:
        return None
    return GuardedPublisher(node, conversions.TFMessage, topics.TF, qos.TF, diag)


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
        try:
            node = node_cls()
        except (KeyboardInterrupt, ExternalShutdownException, StartupError, BundleError):
            raise
        except Exception as exc:  # a bug, or a bundle no check foresaw: one line
            if os.environ.get('IPIN_LOC_DEBUG'):
                raise
            raise StartupError(f'{type(exc).__name__}: {exc}') from None
        executor = make_executor(node)
        node.get_logger().info('ready')  # start-up (imports, model) is done
        spin(executor)
    except (StartupError, BundleError) as exc:  # a component read on first use: BundleError
        print(f'{_node_name(node_cls)}: cannot start: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_further_interrupts()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ignore_further_interrupts() -> None:
    """The node is ending: a second SIGINT (Ctrl-C reaches the whole process group, then the
    graph's stop() sends its own) must not raise a KeyboardInterrupt into the clean-up (a
    traceback from torch's exit handlers). SIGTERM and SIGKILL still end the process."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (a node run inside a test): nothing to do
        pass


EXECUTORS = ('events', 'single')
# spin() of the Jazzy EventsExecutor (rclpy 7.1) busy-loops and never fires timers; spin_once
# with a timeout serves subscriptions and timers alike, so both executors are driven this way.
SPIN_ONCE_TIMEOUT_S = 0.5


def new_executor(kind: str, context=None):
    """'events': rclpy's C++ EventsExecutor, lighter per message than the Python
    SingleThreadedExecutor, which rebuilds its wait set in Python for every callback
    (benchmarks/bench_executor.py); it also serves callbacks in arrival order. 'single': the
    SingleThreadedExecutor."""
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        raise StartupError(f'executor {kind!r}: expected one of {", ".join(EXECUTORS)}')
    if EventsExecutor is None:
        raise StartupError('this rclpy has no EventsExecutor: pass -p executor:=single')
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
    except KeyboardInterrupt:
        if executor.context.ok():
            raise
    except Exception:
        if executor.context.ok():  # a real error, not the shutdown
            raise


def spin_in_thread(context, nodes) -> object:
    """A new 'events' executor on `context` serving `nodes` from a daemon thread (a
    program's own nodes beside its main work); `shutdown()` it to stop."""
    executor = new_executor('events', context)
    for node in nodes:
        executor.add_node(node)
    threading.Thread(target=spin, args=(executor,), daemon=True).start()
    return executor


class OwnedContext:
    """The rclpy Context a helper runs in: the one it is given (shared with others, left
    alone), or, given None, a new initialised one of its own that `close()` shuts down."""

    def __init__(self, context=None) -> None:
        self.owned = context is None
        if self.owned:
            context = rclpy.Context()
            rclpy.init(context=context, args=[])
        self.context = context

    def close(self) -> None:
        if self.owned:
            self.context.try_shutdown()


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
