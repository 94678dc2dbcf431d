"""rosbag2's MCAP layout (profile, encodings, metadata names) and ros2msg message definitions.

ROS-free: the .msg files are found through AMENT_PREFIX_PATH (the ament index is a folder
layout). Shared by the writer, the reader and the recorder.
"""

import importlib
import os
from pathlib import Path
import re
from typing import Any, Optional, Sequence

from delta_bringup.bag_errors import DefinitionNotFoundError, TypeNotInstalledError

#: MCAP profile, schema and message encodings of rosbag2's MCAP storage.
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
#: The line rosbag2 puts before each dependency of a ros2msg schema (then 'MSG: pkg/Type').
DEFINITION_SEPARATOR = '=' * 80
#: Name of the metadata record our recorder writes at the end (per-topic counts, options).
RECORDER_METADATA = 'delta_bag_record'
#: rosbag2 reads the QoS of a bag without a 'rosbag2' metadata record as format version 9
#: (string enums) or, when the record has no serialized_metadata, as version 8 (integer
#: enums, also understood by Humble and Iron). We write integers and this record.
ROSBAG2_METADATA = 'rosbag2'
#: The hardware sample, whose sequence numbers show what a recording lost.
HARDWARE_STATE_TYPE = 'delta_msgs/msg/HardwareState'
#: The magic bytes an MCAP file starts and ends with.
MCAP_MAGIC = b'\x89MCAP0\r\n'
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2's pattern for the field types of a .msg (local_message_definition_source.cpp).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')
_MAX_DEFINITION_DEPTH = 50  # as rosbag2


def size_text(n: int) -> str:
    """Return a byte count in words (B, kB, MB)."""
    return f'{n / 1e6:.2f} MB' if n >= 1e6 else f'{n / 1e3:.1f} kB' if n >= 1e3 else f'{n} B'


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """Split 'pkg/msg/Type' or 'pkg/Type' into (pkg, 'msg', Type); ValueError otherwise."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"not a ROS type name: '{type_name}' (expected pkg/msg/Type)")
    package, namespace, name = match.groups()
    return package, namespace or 'msg', name


def normalize_type_name(type_name: str) -> str:
    """Return the full 'pkg/msg/Type' form of 'pkg/Type' or 'pkg/msg/Type'."""
    return '/'.join(split_type_name(type_name))


def import_message_type(type_name: str) -> Any:
    """Import the generated Python class of 'pkg/msg/Type'; TypeNotInstalledError if absent."""
    try:
        package, namespace, name = split_type_name(type_name)
    except ValueError as exc:
        raise TypeNotInstalledError(str(exc)) from None
    try:
        module = importlib.import_module(f'{package}.{namespace}')
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise TypeNotInstalledError(
            f"type '{package}/{namespace}/{name}' is not installed here ({exc}); build and "
            f"source the package '{package}'") from None


def ament_prefixes() -> list[Path]:
    """Return the install prefixes of AMENT_PREFIX_PATH, in order."""
    return [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def package_share_directory(package: str, prefixes: Optional[Sequence[Path]] = None) -> Path:
    """Find <prefix>/share/<package> through the ament index marker, as ament_index does."""
    search = ament_prefixes() if prefixes is None else list(prefixes)
    for prefix in search:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.is_file():
            return prefix / 'share' / package
    raise DefinitionNotFoundError(
        f"package '{package}' is not in the ament index (searched "
        f"{', '.join(map(str, search)) or 'nothing: AMENT_PREFIX_PATH is empty'})")


def _definition_dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a .msg text, sorted, as rosbag2 finds them."""
    found = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVE_TYPES:
            continue
        found.add(name if '/' in name else f'{package}/{name}')
    return sorted(found)


def message_definition(type_name: str, prefixes: Optional[Sequence[Path]] = None) -> str:
    """Return the self-contained ros2msg text of a type, byte for byte as rosbag2 writes it.

    The type's installed .msg text (comments kept) comes first; then every dependency,
    recursively and once each (depth first, sorted by name at each level), after a line of
    80 '=' and a line 'MSG: pkg/Type' naming it as the field declaration does.
    """
    cache: dict[str, tuple[str, list[str]]] = {}

    def load(name: str) -> tuple[str, list[str]]:
        if name not in cache:
            try:
                package, namespace, short = split_type_name(name)
            except ValueError as exc:
                raise DefinitionNotFoundError(str(exc)) from None
            path = package_share_directory(package, prefixes) / namespace / f'{short}.msg'
            try:
                text = path.read_bytes().decode('utf-8')
            except FileNotFoundError:
                raise DefinitionNotFoundError(
                    f"no message definition for '{name}': {path} does not exist") from None
            cache[name] = (text, _definition_dependencies(text, package))
        return cache[name]

    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f'definition of {type_name} nests too deep')
        text, dependencies = load(name)
        out = [text]
        for dep in dependencies:
            if dep not in seen:
                seen.add(dep)
                out.append(f'\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n')
                out.append(append(dep, depth - 1))
        return ''.join(out)

    return append(type_name, _MAX_DEFINITION_DEPTH)
