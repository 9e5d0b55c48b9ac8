#!/usr/bin/env python3
"""The node reference, generated from the nodes themselves: each node's parameter file
(ros2_ws/src/ipin_loc_nodes/config/NODE.yaml) and its tables in README.md (between
`<!-- reference:NODE -->` and `<!-- /reference -->`), plus the launch file's arguments
(`<!-- reference:launch -->`).

Each node is constructed in this process (rclpy, a model bundle) in both QoS modes; what it
declares (name, type, default, range, description) and the topics it subscribes and publishes
(type, QoS) are what the files say. Defaults that come from the model are those of a bundle
trained with the default settings, the one this script trains on simulated walks when no
--model is given (about a minute).

    .venv/bin/python tools/node_reference.py [--model MODEL_DIR]   # rewrite the files
    .venv/bin/python tools/node_reference.py --check                # exit 1 when out of date

tests/nodes/test_node_reference.py keeps the files equal to the nodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import sys
import tempfile
import textwrap
import types
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

from ipin_loc_msgs_py import qos
from ipin_loc_msgs_py.topics import NODES

from ipin_loc_nodes import node_common
from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.pdr.heading import HeadingConfig
from ipin_loc_nodes.core.windows import WindowConfig
from ipin_loc_nodes.offline.training import TrainConfig, find_logs, load_logs, train_bundle
from ipin_loc_nodes.sim import simulate

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / 'ros2_ws' / 'src' / 'ipin_loc_nodes'
CONFIG = PACKAGE / 'config'
LAUNCH_FILE = PACKAGE / 'launch' / 'ipin_loc.launch.py'
README = REPO / 'README.md'
BEGIN, END = '<!-- reference:{} -->', '<!-- /reference -->'
BUILTIN = ('/parameter_events', '/rosout')  # every rclpy node's own topics
BUILTIN_PARAMETERS = ('start_type_description_service',)  # rclpy's, not ours
ALIASES = {'kalman_fusion': {'replay'}}  # old names: documented, not set by the YAML
# rclpy declares it in every node, without a description.
USE_SIM_TIME = ("Take the node's clock from /clock (ipin-loc play publishes log time there) "
                'instead of the system clock. Every computation uses header stamps (log time) '
                'either way; this changes only timers and log times.')
MODEL_DIR_TEXT = {True: 'Required: pass -p model_dir:=DIR.',
                  False: "Optional for this node: '' keeps the window settings below."}


@dataclass
class Parameter:
    name: str
    type: str
    default: object
    range: str
    description: str
    from_model: bool


@dataclass
class Endpoint:
    topic: str
    type: str
    qos: dict[str, str] = field(default_factory=dict)  # mode -> profile text
    note: str = ''


@dataclass
class NodeReference:
    name: str
    summary: str
    model_required: bool
    parameters: list[Parameter]
    subscribes: list[Endpoint]
    publishes: list[Endpoint]


# ----------------------------------------------------------------------------- the nodes


def _fields(cls: type, prefix: str = '') -> set[str]:
    return {prefix + f.name for f in dataclasses.fields(cls)}


def model_derived(name: str) -> set[str]:
    """Parameters whose default the node takes from the model bundle (its config dataclasses,
    declared with node_common.declare_config, and the PDR choice)."""
    return {'imu_windower': _fields(WindowConfig),
            'deep_pdr': {'pdr'} | _fields(HeadingConfig, 'heading_'),
            'kalman_fusion': {'pdr'} | _fields(FusionConfig)}.get(name, set())


def qos_text(profile) -> str:
    parts = ['RELIABLE' if profile.reliability == ReliabilityPolicy.RELIABLE else 'BEST_EFFORT']
    parts.append('KEEP_ALL' if profile.history == HistoryPolicy.KEEP_ALL
                 else f'KEEP_LAST {profile.depth}')
    if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        parts.append('TRANSIENT_LOCAL')
    return ', '.join(parts)


def type_name(msg_type) -> str:
    module = msg_type.__module__.split('.')
    return f'{module[0]}/msg/{msg_type.__name__}'


def range_text(descriptor) -> str:
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges:
            low, high = ranges[0].from_value, ranges[0].to_value
            if not math.isfinite(high) or high >= 2**63 - 1:
                return f'>= {low:g}'
            return f'[{low:g}, {high:g}]'
    return ''


TYPE_NAMES = {1: 'bool', 2: 'int', 3: 'double', 4: 'string'}


def describe(name: str, model_dir: Path) -> NodeReference:
    """Construct node `name` with `model_dir` in each QoS mode: its declarations and topics."""
    module = importlib.import_module(f'ipin_loc_nodes.{name}')
    cls = getattr(module, ''.join(part.title() for part in name.split('_')))
    declared: dict[str, tuple] = {}
    original = Node.declare_parameter

    def recording(self, pname, value=None, descriptor=None, ignore_override=False):
        declared.setdefault(pname, (value, descriptor))
        return original(self, pname, value, descriptor, ignore_override)

    endpoints: dict[str, dict[tuple, Endpoint]] = {'sub': {}, 'pub': {}}
    Node.declare_parameter = recording
    try:
        for mode in (qos.LIVE, qos.REPLAY):
            context = rclpy.Context()
            rclpy.init(context=context, args=[])
            try:
                node = cls(context=context, parameter_overrides=[
                    RosParameter('model_dir', value=str(model_dir)),
                    RosParameter('qos', value=mode)])
                executor = node_common.make_executor(node)  # declares `executor`, as run_node
                seen = {'sub': [(s.topic_name, s.msg_type, s.qos_profile)
                                for s in node.subscriptions],
                        'pub': [(p.topic_name, p.msg_type, p.qos_profile)
                                for p in node.publishers]}
                if getattr(node, 'tf_pub', 'none') is None:  # no tf2_msgs here (PyPI)
                    seen['pub'].append(('/tf', None, qos.TF))
                for kind, items in seen.items():
                    for k, (topic, msg_type, profile) in enumerate(items):
                        if topic in BUILTIN:
                            continue
                        key = (topic, sum(t == topic for t, _, _ in items[:k]))
                        end = endpoints[kind].setdefault(key, Endpoint(
                            topic, 'tf2_msgs/msg/TFMessage' if msg_type is None
                            else type_name(msg_type)))
                        end.qos[mode] = qos_text(profile)
                        if msg_type is None:
                            end.note = 'only with tf2_msgs: a full ROS install'
                executor.shutdown()
                node.destroy_node()
            finally:
                context.try_shutdown()
    finally:
        Node.declare_parameter = original

    derived = model_derived(name)
    parameters = []
    for pname, (value, descriptor) in sorted(declared.items()):
        if pname in BUILTIN_PARAMETERS:
            continue
        if pname == 'model_dir':
            value = ''
        text = (descriptor.description if descriptor is not None else '') or ''
        if pname == 'use_sim_time':
            text = USE_SIM_TIME
        kind = TYPE_NAMES.get(descriptor.type if descriptor is not None else 0,
                              type(value).__name__)
        parameters.append(Parameter(pname, kind, value, range_text(descriptor) if descriptor
                                    else '', text, pname in derived))
    required = name != 'imu_windower'
    return NodeReference(name, (module.__doc__ or name).strip().splitlines()[0],
                         required, parameters, list(endpoints['sub'].values()),
                         list(endpoints['pub'].values()))


# ----------------------------------------------------------------------------- the files


def _scalar(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()


def _comment(text: str, indent: str) -> list[str]:
    return textwrap.wrap(text, 99 - len(indent) - 2, initial_indent=f'{indent}# ',
                         subsequent_indent=f'{indent}# ', break_on_hyphens=False)


def render_yaml(ref: NodeReference) -> str:
    rel = f'ros2_ws/src/ipin_loc_nodes/config/{ref.name}.yaml'
    head = [
        f'{ref.summary}',
        '',
        'Generated by tools/node_reference.py from the declarations in the node; change those, '
        'then run `.venv/bin/python tools/node_reference.py`. Every parameter is read once, at '
        'start-up. A line commented out is not set by this file: model_dir (always given on '
        'the command line, in any order with this file) and the settings whose default comes '
        'from the model (the value shown is that of a model trained with the default '
        'settings; uncomment a line to override the model).',
        '',
    ]
    lines = []
    for paragraph in head:
        lines += _comment(paragraph, '') if paragraph else ['#']
    lines.append(f'# Start: .venv/bin/{ref.name} --ros-args --params-file {rel}'
                 + (' -p model_dir:=MODEL_DIR' if ref.model_required else ''))
    lines += [f'/**/{ref.name}:  # this node in any namespace (-r __ns:=/x)',
              '  ros__parameters:']
    for p in ref.parameters:
        text = p.description
        if p.name == 'model_dir':
            text = f'{text} {MODEL_DIR_TEXT[ref.model_required]}'
        if p.range:
            text = f'{text} Range {p.range}.'
        lines += _comment(text, '    ')
        setting = f'{p.name}: {_scalar(p.default)}'
        unset = p.name == 'model_dir' or p.from_model or p.name in ALIASES.get(ref.name, ())
        lines.append(f'    # {setting}' if unset else f'    {setting}')
    return '\n'.join(lines) + '\n'


def _cell(text: str) -> str:
    return str(text).replace('|', '\\|').replace('\n', ' ')


def render_readme(ref: NodeReference) -> str:
    lines = [f'**`{ref.name}`**: {_cell(ref.summary.split(": ", 1)[-1])}', '']
    for title, ends in (('Subscribes', ref.subscribes), ('Publishes', ref.publishes)):
        lines += [f'| {title} | type | QoS `live` | QoS `replay` |', '| --- | --- | --- | --- |']
        for e in ends:
            note = f' ({e.note})' if e.note else ''
            lines.append(f'| `{e.topic}`{note} | `{e.type}` | {e.qos.get("live", "")} | '
                         f'{e.qos.get("replay", "")} |')
        lines.append('')
    lines += ['| Parameter | type | default | range | description |',
              '| --- | --- | --- | --- | --- |']
    for p in ref.parameters:
        default = f'`{_scalar(p.default)}`'
        if p.name == 'model_dir' and ref.model_required:
            default = 'required'
        elif p.from_model:
            default += ' (model)'
        lines.append(f'| `{p.name}` | {p.type} | {default} | {p.range} | '
                     f'{_cell(p.description)} |')
    frames = [f'`{p.name}` = `{p.default}`' for p in ref.parameters
              if p.name.endswith('frame_id')]
    lines += ['', f'Frames: {", ".join(frames)}.']
    return '\n'.join(lines)


def launch_arguments() -> list[tuple[str, str, str]]:
    """(name, default, description) of each DeclareLaunchArgument, by running the launch file
    against stand-ins of `launch` and `launch_ros` (not on PyPI)."""
    calls = launch_calls()
    return [(c['args'][0], c['kwargs'].get('default_value', '(required)'),
             c['kwargs'].get('description', '')) for c in calls['DeclareLaunchArgument']]


def launch_calls(share: Path = PACKAGE) -> dict[str, list[dict]]:
    """Every LaunchDescription / DeclareLaunchArgument / Node / LaunchConfiguration the launch
    file makes, with its arguments; the package share is the source tree."""
    calls: dict[str, list[dict]] = {}

    def stand_in(kind: str):
        class Recorded:
            def __init__(self, *args, **kwargs) -> None:
                calls.setdefault(kind, []).append({'args': args, 'kwargs': kwargs})
                self.args, self.kwargs = args, kwargs
        Recorded.__name__ = kind
        return Recorded

    modules = {
        'ament_index_python': {}, 'ament_index_python.packages':
            {'get_package_share_directory': lambda name: str(share)},
        'launch': {'LaunchDescription': stand_in('LaunchDescription')},
        'launch.actions': {'DeclareLaunchArgument': stand_in('DeclareLaunchArgument')},
        'launch.substitutions': {'LaunchConfiguration': stand_in('LaunchConfiguration')},
        'launch_ros': {}, 'launch_ros.actions': {'Node': stand_in('Node')},
    }
    saved = {name: sys.modules.get(name) for name in modules}
    try:
        for name, attrs in modules.items():
            module = types.ModuleType(name)
            module.__dict__.update(attrs)
            sys.modules[name] = module
        namespace: dict = {'__name__': 'launch_file', '__file__': str(LAUNCH_FILE)}
        exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), 'exec'), namespace)
        namespace['generate_launch_description']()
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
    return calls


def render_launch() -> str:
    lines = ['| Launch argument | default | description |', '| --- | --- | --- |']
    for name, default, text in launch_arguments():
        empty = "''"
        shown = 'required' if default == '(required)' else f'`{default or empty}`'
        lines.append(f'| `{name}` | {shown} | {_cell(text)} |')
    return '\n'.join(lines)


def replace_block(text: str, name: str, body: str) -> str:
    begin = BEGIN.format(name)
    if begin not in text:
        raise ValueError(f'README.md has no {begin} block')
    head, rest = text.split(begin, 1)
    if END not in rest:
        raise ValueError(f'README.md: {begin} has no {END}')
    return f'{head}{begin}\n{body}\n{END}{rest.split(END, 1)[1]}'


def expected_files(refs: list[NodeReference], readme: str) -> dict[Path, str]:
    """Path -> the text it must have."""
    files = {CONFIG / f'{r.name}.yaml': render_yaml(r) for r in refs}
    for r in refs:
        readme = replace_block(readme, r.name, render_readme(r))
    files[README] = replace_block(readme, 'launch', render_launch())
    return files


def tiny_model(out: Path) -> Path:
    """A bundle trained with the default settings on simulated walks (tiny epochs): the model
    defaults of the reference are those of any default training."""
    simulate(out / 'sim', seed=3, n_train=4, n_test=0)
    logs = load_logs(find_logs([out / 'sim']), progress=lambda _m: None)
    return train_bundle(logs, out / 'model', TrainConfig(pdr_epochs=2, wifi_max_epochs=40),
                        progress=lambda _m: None)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path, help='a model bundle (default: train a tiny one)')
    parser.add_argument('--check', action='store_true',
                        help='write nothing; exit 1 when a file differs from the nodes')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='node-reference-') as tmp:
        model = args.model or tiny_model(Path(tmp))
        refs = [describe(name, model) for name in NODES]
    stale = []
    for path, text in expected_files(refs, README.read_text()).items():
        if path.read_text() != text:
            stale.append(path)
            if not args.check:
                path.write_text(text)
    for path in stale:
        print(f'{"out of date" if args.check else "wrote"} {path.relative_to(REPO)}')
    return 1 if args.check and stale else 0


if __name__ == '__main__':
    sys.exit(main())
