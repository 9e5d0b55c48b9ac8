"""The layout of MCAP files as rosbag2 (Jazzy) writes them: schemas, QoS metadata, typestore.

rosbag2's MCAP plugin writes: header profile `ros2`; one `ros2msg` schema per type whose text is
the type's .msg file, then each dependency once, depth first, sorted per level, behind a
delimiter (`rosbag2_cpp` LocalMessageDefinitionSource); `cdr` channels whose metadata carries
`offered_qos_profiles` (YAML, version-9 strings) and `topic_type_hash`; zstd chunks of 768 KiB.
Every other reader (rosbags, Foxglove, `ros2 bag`) relies on this layout, so it is copied exactly.
`rosbags`' own `generate_msgdef` gives ROS 1 style text (`time stamp`, no comments, no
builtin_interfaces block): decodable, but not what rosbag2 writes, so it is not used here.

Pure Python: no rclpy, no project code (the player imports this package's reader).
The writer is `bag.writer`, the reader `bag.reader`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import sys
from collections.abc import Iterable
from pathlib import Path

import yaml
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
CHUNK_SIZE = 768 * 1024  # mcap::McapWriterOptions default, as rosbag2 uses it
DELIMITER = '=' * 80
# RMW_DURATION_INFINITE as rosbag2 serializes it.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}

# rosbag2's regex for field types in .msg text ("foo_msgs/Bar" in "foo_msgs/Bar[] bar").
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})


# Types that have no wheel here but belong in every recording: their .msg text (as the ROS
# package ships it) and the fields of their rosidl type description. rosbags' typestores have
# them built in, so they can be serialized and read back all the same.
BUILTIN_MSG_TEXT = {'tf2_msgs/msg/TFMessage': 'geometry_msgs/TransformStamped[] transforms\n'}
FIELD_TYPE_NESTED = 1  # rosidl type_description_interfaces/FieldType
FIELD_TYPE_UNBOUNDED_SEQUENCE_OFFSET = 144
_BUILTIN_FIELDS = {'tf2_msgs/msg/TFMessage': [
    ('transforms', FIELD_TYPE_NESTED + FIELD_TYPE_UNBOUNDED_SEQUENCE_OFFSET,
     'geometry_msgs/msg/TransformStamped')]}


class McapFormatError(ValueError):
    """A file that is not a readable rosbag2-style MCAP, or a type whose definition is missing."""


# The message packages a bag may name (those ipin-loc publishes and records, and what they
# are built of): a schema name decides nothing else. Importing `pkg.msg` for any name a file
# gives would run that module's import-time code (a schema 'this/msg/X' printed the Zen of
# Python).
MESSAGE_PACKAGES = ('builtin_interfaces', 'std_msgs', 'geometry_msgs', 'sensor_msgs',
                    'nav_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'tf2_msgs')
_TYPE_NAME = re.compile(r'[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*')


def check_message_type(msgtype: str) -> str:
    """The full name of a message type a bag may carry; McapFormatError (one line) for a name
    that is malformed or outside MESSAGE_PACKAGES."""
    full = full_type_name(msgtype)
    if not _TYPE_NAME.fullmatch(full):
        raise McapFormatError(f'invalid message type name {msgtype[:80]!r}')
    if full.split('/')[0] not in MESSAGE_PACKAGES:
        raise McapFormatError(f'message type {full} is not one ipin-loc plays (packages: '
                              f'{", ".join(MESSAGE_PACKAGES)})')
    return full


# ---------------------------------------------------------------- message definitions


def share_dirs() -> list[Path]:
    """Where interface files live: AMENT_PREFIX_PATH entries, then this interpreter's prefix."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / 'share' for p in dict.fromkeys(prefixes)]


def _split_type(msgtype: str) -> tuple[str, str, str]:
    parts = str(msgtype).split('/')
    if not all(re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', p) for p in parts):
        raise McapFormatError(f'invalid message type name {str(msgtype)[:80]!r}')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise McapFormatError(f'invalid message type name {msgtype!r}')


def full_type_name(msgtype: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'."""
    return '/'.join(_split_type(msgtype))


@functools.cache
def msg_file_text(msgtype: str) -> str:
    """The installed .msg file of a type, byte for byte (rosbag2 stores it with comments)."""
    package, namespace, name = _split_type(msgtype)
    for share in share_dirs():
        path = share / package / namespace / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    if full_type_name(msgtype) in BUILTIN_MSG_TEXT:
        return BUILTIN_MSG_TEXT[full_type_name(msgtype)]
    raise McapFormatError(f'no .msg file for {msgtype} under {[str(s) for s in share_dirs()]}')


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of .msg text, qualified with the package, sorted (std::set)."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


@functools.cache
def message_definition(msgtype: str) -> str:
    """The `ros2msg` schema text of a type, built exactly as rosbag2's get_full_text builds it."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = msg_file_text(name)
        out = text
        for dep in msg_dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{DELIMITER}\nMSG: {dep}\n' + append(dep)
        return out

    return append(msgtype)


def type_closure(msgtypes: Iterable[str]) -> list[str]:
    """The types and all their dependencies, full names, each once."""
    out: dict[str, None] = {}

    def visit(name: str) -> None:
        full = full_type_name(name)
        if full in out:
            return
        out[full] = None
        for dep in msg_dependencies(msg_file_text(full), _split_type(full)[0]):
            visit(dep)

    for name in msgtypes:
        visit(name)
    return list(out)


@functools.cache
def typestore_for(msgtypes: tuple[str, ...]):
    """A rosbags typestore holding exactly the installed definitions of these types.

    Built from the same .msg files as the schema text, so serializer and schema cannot disagree.
    Its CDR serializer zeroes alignment padding: repeated conversions are byte-identical.
    """
    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    for name in type_closure(msgtypes):
        types.update(get_types_from_msg(msg_file_text(name), name))
    store.register(types)
    return store


# ---------------------------------------------------------------- RIHS01 type hashes


@functools.cache
def type_description(msgtype: str) -> dict:
    """The rosidl type description of a type: {'type_description': ..., 'referenced_type_
    descriptions': [...]}, from the installed .json interface file (or, for a BUILTIN type,
    built from its fields and the installed descriptions of what it references)."""
    package, namespace, name = _split_type(msgtype)
    for share in share_dirs():
        path = share / package / namespace / f'{name}.json'
        if path.is_file():
            return json.loads(path.read_text(encoding='utf-8'))['type_description_msg']
    full = full_type_name(msgtype)
    if full not in _BUILTIN_FIELDS:
        raise McapFormatError(f'no type description (.json) for {msgtype}')
    referenced: dict[str, dict] = {}
    fields = []
    for field_name, type_id, nested in _BUILTIN_FIELDS[full]:
        fields.append({'name': field_name, 'type': {
            'type_id': type_id, 'capacity': 0, 'string_capacity': 0,
            'nested_type_name': nested}, 'default_value': ''})
        if nested:
            desc = type_description(nested)
            referenced[nested] = desc['type_description']
            for ref in desc['referenced_type_descriptions']:
                referenced[ref['type_name']] = ref
    return {'type_description': {'type_name': full, 'fields': fields},
            'referenced_type_descriptions': [referenced[k] for k in sorted(referenced)]}


def _hashable(description: dict) -> dict:
    return {'type_name': description['type_name'],
            'fields': [{'name': f['name'], 'type': f['type']} for f in description['fields']]}


@functools.cache
def type_hash(msgtype: str) -> str:
    """The RIHS01 hash of a type, computed as rosidl_generator_type_description does: sha256
    of the JSON of its type description without default values, referenced types sorted by
    name, separators ', ' and ': ' (it equals the `type_hashes` of the installed .json)."""
    desc = type_description(msgtype)
    hashable = {'type_description': _hashable(desc['type_description']),
                'referenced_type_descriptions': sorted(
                    (_hashable(d) for d in desc['referenced_type_descriptions']),
                    key=lambda d: d['type_name'])}
    text = json.dumps(hashable, separators=(', ', ': '), sort_keys=False)
    return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()


# ---------------------------------------------------------------- QoS metadata


def qos_profile_dict(durability: str = 'volatile', reliability: str = 'reliable',
                     history: str = 'keep_all', depth: int = 0) -> dict:
    """One offered QoS profile in rosbag2's (metadata version 9) field order and spelling."""
    return {
        'history': history,
        'depth': depth,
        'reliability': reliability,
        'durability': durability,
        'deadline': dict(INFINITE_DURATION),
        'lifespan': dict(INFINITE_DURATION),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """YAML as yaml-cpp's Dump writes rosbag2's offered_qos_profiles (block style, no
    final newline)."""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip('\n')


def parse_qos_profiles(text: str) -> list[dict]:
    """offered_qos_profiles YAML -> list of dicts; '' -> []. Integer enums of old bags kept."""
    if not text:
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise McapFormatError(f'bad offered_qos_profiles YAML: {exc}') from None
    if not isinstance(data, list):
        raise McapFormatError('offered_qos_profiles must be a YAML list')
    return [d for d in data if isinstance(d, dict)]


def offers_transient_local(profiles: list[dict]) -> bool:
    """True when the recorded publishers offered transient_local (latched) durability."""
    # Before metadata version 9, enums were integers: RMW durability 1 = transient_local.
    return any(p.get('durability') in ('transient_local', 1) for p in profiles)
