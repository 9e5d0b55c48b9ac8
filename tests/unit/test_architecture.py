"""The tree tells the architecture: layers import only downwards, no import cycle, imports at
module top unless deferred on purpose (with a comment saying so)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / 'ros2_ws' / 'src'
PACKAGES = ('ipin_loc_msgs_py', 'ipin_loc_nodes')
NODE_MODULES = ('imu_windower', 'deep_pdr', 'wifi_locator', 'kalman_fusion', 'projection')
ROS = ('rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',
       'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'tf2_msgs')

# Layer (a subpackage, or 'nodes' for the node files and their shared modules) -> what it may
# not import. The pure core knows no ROS, files or offline work.
FORBIDDEN = {
    'core': ('ipin_loc_nodes.data', 'ipin_loc_nodes.offline', 'ipin_loc_nodes.sim',
             'ipin_loc_nodes.bag', 'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands',
             'ipin_loc_nodes.conversions', 'ipin_loc_nodes.node_common',
             'ipin_loc_msgs_py.qos', *ROS),
    'data': ('ipin_loc_nodes.offline', 'ipin_loc_nodes.sim', 'ipin_loc_nodes.bag',
             'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands', *ROS),
    'offline': ('ipin_loc_nodes.bag', 'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands',
                'ipin_loc_nodes.conversions', 'ipin_loc_nodes.node_common', *ROS),
    'sim': ('ipin_loc_nodes.core', 'ipin_loc_nodes.data', 'ipin_loc_nodes.offline',
            'ipin_loc_nodes.bag', 'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands', *ROS),
    'bag': ('ipin_loc_nodes.offline', 'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands',
            'ipin_loc_nodes.sim'),
    'nodes': ('ipin_loc_nodes.offline', 'ipin_loc_nodes.runtime', 'ipin_loc_nodes.commands',
              'ipin_loc_nodes.sim', 'ipin_loc_nodes.bag'),
    'runtime': ('ipin_loc_nodes.commands', 'ipin_loc_nodes.sim'),
    # The EvaalAPI source sits beside the runner (it uses its graph and listener); its
    # protocol, client and server modules import no ROS (checked below).
    'evaal': ('ipin_loc_nodes.commands', 'ipin_loc_nodes.sim', 'ipin_loc_nodes.offline'),
    'msgs': ('ipin_loc_nodes', *[r for r in ROS if r != 'rclpy']),
}


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        root = SRC / package / package
        for path in sorted(root.rglob('*.py')):
            parts = path.relative_to(root).with_suffix('').parts
            if parts[-1] == '__init__':
                parts = parts[:-1]
            out['.'.join((package, *parts))] = path
    return out


MODULES = _modules()


def _layer(module: str) -> str:
    parts = module.split('.')
    if parts[0] == 'ipin_loc_msgs_py':
        return 'msgs'
    if len(parts) > 2 or (len(parts) == 2 and (SRC / 'ipin_loc_nodes' / 'ipin_loc_nodes'
                                               / parts[1]).is_dir()):
        return parts[1]
    return 'nodes' if len(parts) == 2 and parts[1] != 'cli' else 'cli'


def _imports(path: Path):
    """(imported module, line, at module level) of every import statement."""
    tree = ast.parse(path.read_text())
    top = set()
    for node in tree.body:  # a module-level try/except import counts as top level
        top.update(id(n) for n in ast.walk(node) if not isinstance(
            node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f'{node.module}.{alias.name}'
                yield (full if full in MODULES else node.module), node.lineno, id(node) in top


def _internal(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition('.')[0]
    return name or None


def test_every_module_is_found():
    assert 'ipin_loc_nodes.core.fusion.filter' in MODULES
    assert {f'ipin_loc_nodes.{n}' for n in NODE_MODULES} <= set(MODULES)
    assert _layer('ipin_loc_nodes.core.fusion.filter') == 'core'
    assert _layer('ipin_loc_nodes.kalman_fusion') == 'nodes'
    assert _layer('ipin_loc_nodes.conversions') == 'nodes'


@pytest.mark.parametrize('module', sorted(MODULES))
def test_layers_import_only_what_they_may(module):
    forbidden = FORBIDDEN.get(_layer(module), ())
    bad = [(name, line) for name, line, _ in _imports(MODULES[module])
           if any(name == f or name.startswith(f + '.') for f in forbidden)]
    assert not bad, f'{module} ({_layer(module)}) imports {bad}'


@pytest.mark.parametrize('module', ['protocol', 'client', 'server', 'causal'])
def test_evaal_protocol_client_and_server_know_no_ros(module):
    names = [name for name, _, _ in _imports(MODULES[f'ipin_loc_nodes.evaal.{module}'])]
    assert not [n for n in names if n.split('.')[0] in ROS or 'runtime' in n]


def test_no_import_cycle():
    graph = {m: {d for name, _, _ in _imports(p) if (d := _internal(name)) and d != m}
             for m, p in MODULES.items()}
    # A package imports its own __init__ first: that edge is not a cycle of the design.
    for m in graph:
        graph[m] = {d for d in graph[m] if not m.startswith(d + '.')}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError(' -> '.join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_imports_are_at_module_top_unless_deferred_on_purpose():
    """A deferred import is a decision: a comment saying 'on purpose' sits in its function or
    just above it."""
    missing = []
    for module, path in MODULES.items():
        lines = path.read_text().splitlines()
        tree = ast.parse('\n'.join(lines))
        for func in ast.walk(tree):
            if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            deferred = [n for n in ast.walk(func) if isinstance(n, (ast.Import, ast.ImportFrom))]
            if not deferred:
                continue
            start = func.decorator_list[0].lineno if func.decorator_list else func.lineno
            context = '\n'.join(lines[max(0, start - 4):func.end_lineno])
            if 'on purpose' not in context:
                missing.append(f'{module}:{deferred[0].lineno}')
    assert not missing, missing
