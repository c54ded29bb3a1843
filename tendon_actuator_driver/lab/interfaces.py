"""Message definitions and type hashes of ROS interfaces, read from installed packages.

What a rosbag2 MCAP bag stores about each topic's type (`bag`): the schema text, the
`.msg` (or `.idl`) file followed by every nested type's definition, byte for byte as
`ros2 bag record` writes it, and the RIHS01 type hash from the package's type
description JSON. Plain Python over the files under `share/<pkg>/`; no rclpy.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import sys
from typing import List, Optional, Sequence

__all__ = ['ament_prefixes', 'DEFINITION_DELIMITER', 'message_definition',
           'type_description_hash']

#: Separates the nested types' definitions in a schema text (rosbag2_storage_mcap's).
DEFINITION_DELIMITER = '=' * 80 + '\n'


_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# The same patterns rosbag2_storage_mcap's message_definition_cache.cpp uses, so the
# schema text matches what `ros2 bag record` writes byte for byte.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
_MAX_DEPTH = 50


def ament_prefixes() -> List[Path]:
    """Return the install prefixes to search: AMENT_PREFIX_PATH, then this interpreter's.

    The interpreter's prefix covers ROS installed from PyPI wheels into a virtualenv,
    which ship share/ament_index without setting AMENT_PREFIX_PATH.
    """
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    own = Path(sys.prefix)
    if own not in prefixes and (own / 'share' / 'ament_index').is_dir():
        prefixes.append(own)
    return prefixes


def _share_directory(package: str, prefixes: Sequence[Path]) -> Optional[Path]:
    for prefix in prefixes:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.exists():
            return prefix / 'share' / package
    for prefix in prefixes:  # a prefix without an ament index, e.g. a bare share tree
        if (prefix / 'share' / package).is_dir():
            return prefix / 'share' / package
    return None


def _interface_file(
        type_name: str, extension: str, prefixes: Sequence[Path]) -> tuple[str, Optional[Path]]:
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f'not a ROS interface type name: {type_name!r}')
    package, namespace, name = match.group(1), match.group(2) or 'msg', match.group(3)
    share = _share_directory(package, prefixes)
    if share is None:
        return package, None
    candidate = share / namespace / f'{name}{extension}'
    return package, candidate if candidate.is_file() else None


def _full_text(root: str, extension: str, prefixes: Sequence[Path]) -> Optional[str]:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> Optional[str]:
        if depth <= 0:
            raise ValueError(f'type definitions of {root} nest deeper than {_MAX_DEPTH}')
        package, path = _interface_file(type_name, extension, prefixes)
        if path is None:
            return None
        text = path.read_text(encoding='utf-8')
        if extension == '.msg':
            dependencies = set()
            for field_type in _MSG_FIELD_TYPE.findall(text):
                if field_type in _PRIMITIVE_TYPES:
                    continue
                dependencies.add(field_type if '/' in field_type else f'{package}/{field_type}')
        else:
            dependencies = set(_IDL_INCLUDE.findall(text))
        kind = 'MSG' if extension == '.msg' else 'IDL'
        result = text
        for dependency in sorted(dependencies):
            if dependency in seen:
                continue
            seen.add(dependency)
            nested = append(dependency, depth - 1)
            if nested is None:
                raise FileNotFoundError(f'no {extension} definition of {dependency}')
            result += f'\n{DEFINITION_DELIMITER}{kind}: {dependency}\n{nested}'
        return result

    return append(root, _MAX_DEPTH)


def message_definition(type_name: str, prefixes: Optional[Sequence[Path]] = None) -> str:
    """Return the schema text rosbag2 stores for a type, or '' if it is not installed.

    For 'pkg/msg/Type' that is share/pkg/msg/Type.msg followed, for every nested type, by
    a line of 80 '=', a line 'MSG: pkg/Nested' and that type's .msg text (encoding
    'ros2msg'). A type that ships only .idl files gives the same structure with 'IDL:'
    lines, the root one first (encoding 'ros2idl').
    """
    prefixes = ament_prefixes() if prefixes is None else [Path(p) for p in prefixes]
    try:
        text = _full_text(type_name, '.msg', prefixes)
        if text is not None:
            return text
    except FileNotFoundError:
        pass
    try:
        text = _full_text(type_name, '.idl', prefixes)
    except FileNotFoundError:
        return ''
    if text is None:
        return ''
    return f'{DEFINITION_DELIMITER}IDL: {type_name}\n{text}'


def type_description_hash(type_name: str, prefixes: Optional[Sequence[Path]] = None) -> str:
    """Return a type's RIHS01 hash from the type description JSON rosidl installs, or ''."""
    prefixes = ament_prefixes() if prefixes is None else [Path(p) for p in prefixes]
    _, path = _interface_file(type_name, '.json', prefixes)
    if path is None:
        return ''
    match = _TYPE_NAME.match(type_name)
    assert match is not None
    full_name = f'{match.group(1)}/{match.group(2) or "msg"}/{match.group(3)}'
    with open(path, encoding='utf-8') as f:
        description = json.load(f)
    for entry in description.get('type_hashes', []):
        if entry.get('type_name') == full_name:
            return str(entry.get('hash_string', ''))
    return ''
