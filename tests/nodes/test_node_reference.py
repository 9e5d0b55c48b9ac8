"""The node reference is the nodes': each node's parameter file (config/NODE.yaml) and its README
tables are what the node itself declares and subscribes/publishes (tools/node_reference.py
generates them), and the launch file starts every node with its file and arguments it knows."""

from __future__ import annotations

import importlib.util
import re
import sys

import pytest
import yaml
from conftest import REPO

from ipin_loc_msgs_py.topics import NODES

spec = importlib.util.spec_from_file_location('node_reference',
                                              REPO / 'tools' / 'node_reference.py')
reference = sys.modules['node_reference'] = importlib.util.module_from_spec(spec)
spec.loader.exec_module(reference)


@pytest.fixture(scope='module')
def refs(tiny_bundle):
    return [reference.describe(name, tiny_bundle) for name in NODES]


def test_parameter_files_and_readme_tables_equal_the_nodes(ros_env, refs):
    stale = [path.relative_to(REPO) for path, text in
             reference.expected_files(refs, reference.README.read_text()).items()
             if path.read_text() != text]
    assert not stale, (f'{stale} differ from the nodes: run `.venv/bin/python '
                       'tools/node_reference.py`')


def test_every_parameter_has_a_description_and_the_files_load_as_ros_parameters(ros_env,
                                                                                 refs):
    for ref in refs:
        assert ref.parameters and all(p.description for p in ref.parameters), ref.name
        data = yaml.safe_load((reference.CONFIG / f'{ref.name}.yaml').read_text())
        values = data[f'/**/{ref.name}']['ros__parameters']
        declared = {p.name: p for p in ref.parameters}
        assert set(values) <= set(declared)
        for name, value in values.items():  # what the file sets is the declared default
            assert value == declared[name].default and not declared[name].from_model, name
        # model_dir is never set by a file, so `-p model_dir:=DIR` wins in any order
        assert 'model_dir' not in values


def test_the_fusion_names_one_mode_per_word(ros_env, refs):
    """`replay` is a QoS mode; the fusion's waiting mode is `wait_for_marks` (`replay` kept as
    its old name, not set by the file)."""
    fusion = next(r for r in refs if r.name == 'kalman_fusion')
    names = {p.name for p in fusion.parameters}
    assert {'wait_for_marks', 'replay', 'lag', 'pdr', 'odom_frame_id'} <= names
    assert 'replay' not in yaml.safe_load((reference.CONFIG / 'kalman_fusion.yaml').read_text()
                                          )['/**/kalman_fusion']['ros__parameters']


def test_launch_file_starts_every_node_with_its_file_and_arguments(ros_env, refs):
    calls = reference.launch_calls()
    declared = {c['args'][0] for c in calls['DeclareLaunchArgument']}
    used = {c['args'][0] for c in calls['LaunchConfiguration']}
    assert used <= declared, 'a LaunchConfiguration without its DeclareLaunchArgument'
    assert all(c['kwargs'].get('description') for c in calls['DeclareLaunchArgument'])
    setup = (REPO / 'ros2_ws' / 'src' / 'ipin_loc_nodes' / 'setup.py').read_text()
    assert "f'{name} = ipin_loc_nodes.{name}:main' for name in NODES" in setup
    by_node = {r.name: {p.name for p in r.parameters} for r in refs}
    started = {}
    for call in calls['Node']:
        kw = call['kwargs']
        files, arguments = kw['parameters']
        assert kw['executable'] == kw['name'] and re.fullmatch(rf'.*/config/{kw["name"]}\.yaml',
                                                               files)
        assert (REPO / 'ros2_ws' / 'src' / 'ipin_loc_nodes' / 'config' /
                f'{kw["name"]}.yaml').is_file()
        assert set(arguments) <= by_node[kw['name']], 'a launch argument the node lacks'
        started[kw['name']] = kw
    assert list(started) == list(NODES)
    # the README documents every launch argument (its table is generated from the file)
    readme = reference.README.read_text()
    assert all(f'| `{name}` |' in readme for name in declared)
