"""ROS 2 message definitions as text (the ``ros2msg`` schema encoding rosbag2 writes into MCAP):
the type's own ``.msg`` file, then every type it depends on, recursively, each after a line of
80 ``=`` and a ``MSG: pkg/msg/Type`` line (rosbag2 docs/message_definition_encoding.md). The
``.msg`` files are the ones the message packages install (``share/<pkg>/msg/<Type>.msg``: the
PyPI wheels put them under the venv's ``share``); also: a message class from its type name and
a message as plain data (for YAML)."""
from __future__ import annotations

import importlib
import os
import re
import sys
from functools import cache
from pathlib import Path

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring', 'time', 'duration'}
DELIMITER = '=' * 80


def _share_dirs() -> list[Path]:
    dirs = [Path(p) / 'share' for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
            if p]
    dirs += [Path(sys.prefix) / 'share', Path(sys.base_prefix) / 'share']
    return [d for d in dict.fromkeys(dirs) if d.is_dir()]


def split_type(name: str) -> tuple[str, str]:
    """'sensor_msgs/msg/Image' or 'sensor_msgs/Image' -> ('sensor_msgs', 'Image')."""
    parts = name.strip('/').split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f'not a message type name: {name!r}')


@cache
def msg_file_text(pkg: str, name: str) -> str:
    """The installed ``share/<pkg>/msg/<name>.msg`` text; FileNotFoundError naming the dirs."""
    for share in _share_dirs():
        f = share / pkg / 'msg' / f'{name}.msg'
        if f.is_file():
            return f.read_text()
    raise FileNotFoundError(f'{pkg}/msg/{name}.msg not found under '
                            f'{", ".join(str(d) for d in _share_dirs())}')


def _field_types(pkg: str, text: str) -> list[tuple[str, str]]:
    """The complex (non-primitive) field types of a .msg text, in order, as (pkg, Type)."""
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        tok = line.split()[0]
        if '=' in line.split(None, 1)[-1] and len(line.split()) >= 2 and \
                re.match(r'^\S+\s+[A-Z0-9_]+\s*=', line):
            continue                                     # a constant
        base = re.sub(r'\[.*\]$', '', tok)               # arrays: T[], T[3], T[<=3]
        base = re.sub(r'<=\d+$', '', base)               # bounded strings
        if base in PRIMITIVES:
            continue
        if '/' in base:
            out.append(split_type(base))
        elif base == 'Header':
            out.append(('std_msgs', 'Header'))
        else:
            out.append((pkg, base))
    return out


@cache
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of a message type ('sensor_msgs/msg/Image')."""
    pkg, name = split_type(type_name)
    top = msg_file_text(pkg, name)
    seen: list[tuple[str, str]] = []

    def visit(p: str, n: str, text: str) -> None:
        for dep in _field_types(p, text):
            if dep not in seen and dep != (pkg, name):
                seen.append(dep)
                visit(dep[0], dep[1], msg_file_text(*dep))

    visit(pkg, name, top)
    parts = [top.rstrip('\n')]
    for p, n in seen:
        parts += [DELIMITER, f'MSG: {p}/msg/{n}', msg_file_text(p, n).rstrip('\n')]
    return '\n'.join(parts) + '\n'


def message_class(type_name: str):
    """The Python class of 'pkg/msg/Type' (ImportError / AttributeError if absent)."""
    pkg, name = split_type(type_name)
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def service_class(type_name: str):
    """The Python class of 'pkg/srv/Type'."""
    parts = type_name.strip('/').split('/')
    pkg, name = parts[0], parts[-1]
    return getattr(importlib.import_module(f'{pkg}.srv'), name)


def to_plain(msg, max_array: int | None = None):
    """A message as plain Python data (dicts, lists, numbers, strings), the shape ``ros2 topic
    echo`` prints; arrays longer than ``max_array`` are cut with a '...' note."""
    if hasattr(msg, 'get_fields_and_field_types'):
        out = {}
        for f, ftype in msg.get_fields_and_field_types().items():
            v = getattr(msg, f)
            if ftype == 'octet' and isinstance(v, (bytes, bytearray)) and len(v) == 1:
                v = v[0]                                  # a `byte` field: its number
            out[f] = to_plain(v, max_array)
        return out
    if isinstance(msg, (bytes, bytearray)):
        msg = list(msg)
    if hasattr(msg, 'tolist') and not isinstance(msg, (str, bytes)):
        msg = msg.tolist()
    if isinstance(msg, (list, tuple)):
        items = list(msg)
        if max_array is not None and len(items) > max_array:
            return [to_plain(v, max_array) for v in items[:max_array]] + [
                f'... ({len(items)} items)']
        return [to_plain(v, max_array) for v in items]
    if hasattr(msg, 'typecode'):                          # array.array
        return to_plain(list(msg), max_array)
    return msg
