"""The five nodes of one or several graphs in one process, on one executor: the role a ROS
component container plays (`ipin-loc graph --single-process`, `ipin-loc run --single-process`).

Each node is the same class as its standalone executable, made with its namespace and its
parameters (model_dir and the overrides; the parameter file applies to all, by node name), so
the topics, the output and the per-node /diagnostics are those of the five processes. The
model bundle is read once for all (data.model.Model.shared). A node that cannot start ends the
process with its reason (exit status 2).

    python -m ipin_loc_nodes.runtime.container --model M [--params F] [--namespace NS ...]
        [--set NODE:KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

import rclpy
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter

from ipin_loc_msgs_py.topics import NODES

from ipin_loc_nodes.data.model_bundle import BundleError
from ipin_loc_nodes.node_common import (
    StartupError,
    ignore_further_interrupts,
    new_executor,
    spin,
)


def _class_of(name: str):
    module = importlib.import_module(f'ipin_loc_nodes.{name}')
    return getattr(module, ''.join(part.title() for part in name.split('_')))


def _overrides(items: list[str]) -> dict[str, list[Parameter]]:
    """['kalman_fusion:lag=3.0', ...] -> {node: [Parameter]}; values parsed as YAML."""
    out: dict[str, list[Parameter]] = {}
    for item in items:
        node, _, rest = item.partition(':')
        key, _, value = rest.partition('=')
        out.setdefault(node, []).append(Parameter(key, value=yaml.safe_load(value)))
    return out


def build(model_dir: str, namespaces: list[str], overrides: dict[str, list[Parameter]],
          context=None) -> list:
    """Every node of every namespace, in data-flow order; StartupError names the node."""
    nodes = []
    for namespace in namespaces:
        for name in NODES:
            params = [Parameter('model_dir', value=str(model_dir)), *overrides.get(name, [])]
            try:
                nodes.append(_class_of(name)(namespace=namespace, parameter_overrides=params,
                                             context=context))
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as exc:  # StartupError, BundleError, or one no check foresaw
                for node in nodes:
                    node.destroy_node()
                if os.environ.get('IPIN_LOC_DEBUG'):
                    raise
                reason = exc if isinstance(exc, (StartupError, BundleError)) else \
                    f'{type(exc).__name__}: {exc}'
                raise StartupError(f'{name}: {reason}') from None
    return nodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', required=True)
    parser.add_argument('--params')
    parser.add_argument('--namespace', action='append', default=[])
    parser.add_argument('--set', action='append', default=[], metavar='NODE:KEY=VALUE')
    args = parser.parse_args(argv)
    ros_args = ['--ros-args', '--params-file', args.params] if args.params else []
    try:
        rclpy.init(args=['container', *ros_args])
    except Exception as exc:  # rcl raises a bare RCLError for a bad --params-file
        print(f'container: cannot start: {str(exc).splitlines()[0]}', file=sys.stderr)
        return 2
    nodes = []
    try:
        nodes = build(args.model, [ns.strip('/') for ns in args.namespace] or [''],
                      _overrides(args.set))
        executor = new_executor('events')
        for node in nodes:
            executor.add_node(node)
            node.get_logger().info('ready')
        spin(executor)
    except StartupError as exc:
        print(f'{exc.args[0].split(":")[0]}: cannot start: {exc.args[0].split(": ", 1)[-1]}',
              file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ignore_further_interrupts()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
