"""What every ipin-loc node shares: parameters, the model, the executor, main().

Nodes stay thin: parameters are read once into the frozen config dataclass the core expects
(`declare_config`), the model bundle is resolved once (`load_model`), every message is counted
(`diagnostics.NodeDiagnostics`), and start-up failures end the process with one clear line
and a non-zero exit status instead of a traceback.
"""

from __future__ import annotations

import dataclasses
import io
import sys
import typing
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # an rclpy before Jazzy: only the 'single' executor
    EventsExecutor = None

from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.model_bundle import BundleError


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


def load_model(node: Node, required: bool = True) -> Model | None:
    """The `model_dir` parameter -> the resolved model (None when optional and unset); a
    missing or bad one is a StartupError naming the file."""
    model_dir = declare(node, 'model_dir', '', 'Trained model directory (ipin-loc train output).')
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
