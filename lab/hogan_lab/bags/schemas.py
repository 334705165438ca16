"""Message definitions and type hashes as rosbag2 Jazzy stores them (no ROS import at import time)."""
from __future__ import annotations

import importlib

import json
import re
import sys
from pathlib import Path
from typing import Callable

from ament_index_python.packages import get_package_share_directory

_DELIMITER = "=" * 80 + "\n"

_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:([a-zA-Z][a-zA-Z0-9_]*)/)?([a-zA-Z][a-zA-Z0-9_]*)$")


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', 'Type'); ValueError naming a bad type_name."""
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise ValueError(f"type_name {type_name!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or "msg", m.group(3)


def interface_share_dirs(package: str) -> list[Path]:
    """Where `package`'s share/ folder may be: the ament index, else the venv's sys.prefix/share."""
    dirs: list[Path] = []
    try:
        dirs.append(Path(get_package_share_directory(package)))
    except Exception:  # noqa: BLE001 - no AMENT_PREFIX_PATH (pip install) or package not indexed
        pass
    dirs.append(Path(sys.prefix) / "share" / package)
    return dirs


def _read_interface(type_name: str, ext: str) -> str | None:
    pkg, ns, name = split_type_name(type_name)
    for d in interface_share_dirs(pkg):
        f = d / ns / f"{name}{ext}"
        if f.is_file():
            return f.read_text(encoding="utf-8")
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)  # rosbag2 keeps them in a std::set


def message_definition(
    type_name: str, read: Callable[[str, str], str | None] = _read_interface
) -> tuple[str, str]:
    """The complete definition of `type_name` as rosbag2 Jazzy stores it: (encoding, text).

    ros2msg: the .msg text, then each dependency once (depth first, sorted), each after a
    line of 80 '=' and a line 'MSG: <name as written>'. Falls back to ros2idl if no .msg
    exists. `read(type_name, ext)` returns a file's text or None. LookupError if neither.
    """
    seen: set[str] = set()

    def walk(name: str, ext: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f"message definition of {type_name!r}: dependencies nest too deep")
        text = read(name, ext)
        if text is None:
            raise FileNotFoundError(name)
        if ext == ".msg":
            deps = _msg_dependencies(text, split_type_name(name)[0])
            tag = "MSG: "
        else:
            deps = sorted(set(_IDL_INCLUDE.findall(text)))
            tag = "IDL: "
        out = text
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _DELIMITER + tag + dep + "\n" + walk(dep, ext, depth - 1)
        return out

    split_type_name(type_name)
    try:
        return "ros2msg", walk(type_name, ".msg", 50)
    except FileNotFoundError:
        seen.clear()
    try:
        return "ros2idl", _DELIMITER + "IDL: " + type_name + "\n" + walk(type_name, ".idl", 50)
    except FileNotFoundError as exc:
        raise LookupError(f"no .msg or .idl definition found for {type_name!r} (missing {exc})") from None


def lookup_type_hash(type_name: str) -> str:
    """RIHS01 type hash of `type_name` from the rosidl type description (share/<pkg>/msg/<T>.json).

    '' if that file is absent. The recorder prefers the hash the publishers announce.
    """
    text = _read_interface(type_name, ".json")
    if text is None:
        return ""
    full = "{}/{}/{}".format(*split_type_name(type_name))
    for entry in json.loads(text).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


def message_class(type_name: str) -> type:
    """'sensor_msgs/msg/JointState' -> the Python class; LookupError naming the type if absent."""
    pkg, ns, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise LookupError(f"message type {type_name!r} is not importable in this Python") from None

