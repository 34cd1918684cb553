"""Full ``ros2msg`` message definitions, built the way rosbag2 Jazzy builds them.

rosbag2 (``rosbag2_cpp::LocalMessageDefinitionSource``) stores, for each topic type, the
type's own ``.msg`` text followed by every type it depends on, recursively and once each.
Each dependency is preceded by a line of 80 ``=`` and a line ``MSG: <pkg>/<Type>``, where
the name is spelled exactly as the field type was written in the referring ``.msg``
(``std_msgs/Header``, ``builtin_interfaces/Time``: no ``/msg/``).  Dependencies of one
definition are visited in sorted order (a ``std::set``), depth first, and the text of each
file is copied verbatim.  Foxglove, ``rosbags`` and ``ros2 bag`` parse that layout.

The ``.msg`` files are looked up at run time in ``<prefix>/share/<pkg>/msg/<Type>.msg`` for
every prefix of ``AMENT_PREFIX_PATH`` and then ``sys.prefix``: pip-installed ROS wheels put
their interface files under the venv's ``share`` even when ``AMENT_PREFIX_PATH`` is unset.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

__all__ = [
    'MessageDefinitionError',
    'message_definition',
    'type_description_hash',
    'interface_prefixes',
    'clear_cache',
]

#: The delimiter line rosbag2 writes before each dependent definition.
DELIMITER = '=' * 80

# The regex rosbag2 uses to find field types: the first word of a line, optionally followed
# by an array suffix.  Comment lines start with '#', which the class does not match.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')

# rosbag2's list, plus 'wstring': rosbag2 would look for a type 'pkg/wstring', fail, and fall
# back to IDL; treating it as primitive keeps a usable ros2msg definition instead.
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')

# A bound on nesting: real interfaces are a few levels deep, so hitting it means a cycle.
_MAX_DEPTH = 50


class MessageDefinitionError(LookupError):
    """A message type's definition cannot be found or built."""


def interface_prefixes() -> list[Path]:
    """Install prefixes searched for interface files, in lookup order, without duplicates."""
    entries = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    entries += [sys.prefix, sys.base_prefix]
    entries.append(str(Path(__file__).resolve().parent))   # share/tf2_msgs: no wheel has it (bag/tf.py)
    seen: set[Path] = set()
    out: list[Path] = []
    for entry in entries:
        path = Path(entry)
        if path not in seen and (path / 'share').is_dir():
            seen.add(path)
            out.append(path)
    return out


def _split(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, namespace, Type)."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise MessageDefinitionError(
            f'invalid message type name {type_name!r}: expected "package/msg/Type"')
    pkg, namespace, name = match.groups()
    return pkg, namespace or 'msg', name


def _find_file(type_name: str, suffix: str) -> Path | None:
    pkg, namespace, name = _split(type_name)
    for prefix in interface_prefixes():
        candidate = prefix / 'share' / pkg / namespace / f'{name}{suffix}'
        if candidate.is_file():
            return candidate
    return None


@functools.cache
def _msg_text(type_name: str) -> str:
    path = _find_file(type_name, '.msg')
    if path is None:
        searched = ', '.join(str(p / 'share') for p in interface_prefixes()) or 'nothing'
        raise MessageDefinitionError(
            f'no .msg definition for {type_name!r} (searched {searched}; '
            'is its interface package installed and on AMENT_PREFIX_PATH?)')
    # Verbatim bytes, as rosbag2 copies them; no newline translation.
    return path.read_bytes().decode('utf-8')


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


@functools.cache
def message_definition(type_name: str) -> str:
    """Complete ``ros2msg`` definition of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``).

    Raises :class:`MessageDefinitionError` naming the type whose ``.msg`` file is missing.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth > _MAX_DEPTH:
            raise MessageDefinitionError(
                f'definition of {type_name!r} nests deeper than {_MAX_DEPTH} levels')
        text = _msg_text(name)
        out = [text]
        for dep in _dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out.append(f'\n{DELIMITER}\nMSG: {dep}\n')
                out.append(append(dep, depth + 1))
        return ''.join(out)

    try:
        return append(type_name, 0)
    except MessageDefinitionError as exc:
        if type_name in str(exc):
            raise
        raise MessageDefinitionError(f'cannot build definition of {type_name!r}: {exc}') from None


@functools.cache
def type_description_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type hash rosbag2 records, read from the generated ``<Type>.json``.

    Returns ``''`` when the interface package ships no type description (rosbag2 also
    writes an empty hash then).
    """
    try:
        path = _find_file(type_name, '.json')
    except MessageDefinitionError:
        return ''
    if path is None:
        return ''
    pkg, namespace, name = _split(type_name)
    full_name = f'{pkg}/{namespace}/{name}'
    try:
        hashes = json.loads(path.read_text('utf-8')).get('type_hashes', [])
    except (OSError, ValueError, AttributeError):
        return ''
    for entry in hashes:
        if isinstance(entry, dict) and entry.get('type_name') == full_name:
            return str(entry.get('hash_string', ''))
    return ''


def clear_cache() -> None:
    """Forget cached definitions (after installing interface packages at run time)."""
    _msg_text.cache_clear()
    message_definition.cache_clear()
    type_description_hash.cache_clear()
