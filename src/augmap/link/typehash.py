"""RIHS01 type hashes (REP-2011) of ROS 2 message types, from rosbags' message definitions.

ROS 2 (Iron and later) names every message type by a hash of its *type description*: the type's
fields (name, field type id, array capacity, string capacity, nested type name) and those of every
type it references, serialised as JSON in a fixed form and hashed with SHA-256. rmw_zenoh puts the
hash in every data key and liveliness token, so a subscriber only matches a publisher whose type
is the same down to the field types.

The description is built here from a rosbags typestore's field definitions, the way
``rosidl_generator_type_description`` builds it from the IDL: ``.msg`` ``char`` is IDL ``uint8``,
``byte`` is ``octet``; constants and default values are not part of the hash.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

RIHS01_PREFIX = "RIHS01_"

# type_description_interfaces/msg/FieldType.msg
_BASE_IDS = {
    "int8": 2,
    "uint8": 3,
    "char": 3,  # .msg char is IDL uint8
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
    "bool": 15,
    "byte": 16,  # .msg byte is IDL octet
    "string": 17,
    "wstring": 18,
}
_NESTED = 1
_BOUNDED_STRING = 21
_BOUNDED_WSTRING = 22
_ARRAY, _BOUNDED_SEQUENCE, _UNBOUNDED_SEQUENCE = 48, 96, 144

# rosbags' Nodetype values
_BASE, _NAME, _ARRAY_NODE, _SEQUENCE_NODE = 1, 2, 3, 4


def _value_type(node: tuple[Any, Any]) -> tuple[int, int, str]:
    """(type id, string capacity, nested type name) of a scalar field node."""
    kind, spec = int(node[0]), node[1]
    if kind == _NAME:
        return _NESTED, 0, str(spec)
    if kind != _BASE:
        raise ValueError(f"nested arrays are not ROS message fields: {node!r}")
    name, bound = str(spec[0]), int(spec[1] or 0)
    if name not in _BASE_IDS:
        raise ValueError(f"no ROS 2 field type for {name!r}")
    if name == "string" and bound > 0:
        return _BOUNDED_STRING, bound, ""
    if name == "wstring" and bound > 0:
        return _BOUNDED_WSTRING, bound, ""
    return _BASE_IDS[name], 0, ""


def field_type(node: tuple[Any, Any]) -> dict[str, Any]:
    """The ``FieldType`` of one rosbags field node, as the hash serialises it."""
    kind = int(node[0])
    capacity = 0
    if kind == _ARRAY_NODE:
        inner, length = node[1]
        tid, scap, nested = _value_type(inner)
        tid += _ARRAY
        capacity = int(length)
    elif kind == _SEQUENCE_NODE:
        inner, bound = node[1]
        tid, scap, nested = _value_type(inner)
        # rosidl records the capacity of fixed arrays only, not a bounded sequence's bound
        tid += _BOUNDED_SEQUENCE if int(bound or 0) > 0 else _UNBOUNDED_SEQUENCE
    else:
        tid, scap, nested = _value_type(node)
    return {
        "type_id": tid,
        "capacity": capacity,
        "string_capacity": scap,
        "nested_type_name": nested,
    }


def individual_description(fielddefs: dict[str, Any], name: str) -> dict[str, Any]:
    """``IndividualTypeDescription`` of ``name`` (``pkg/msg/Type``) without default values."""
    if name not in fielddefs:
        raise KeyError(f"type {name!r} is not in the typestore")
    _consts, fields = fielddefs[name]
    return {
        "type_name": name,
        "fields": [{"name": fname, "type": field_type(node)} for fname, node in fields],
    }


def type_description(fielddefs: dict[str, Any], name: str) -> dict[str, Any]:
    """The full ``TypeDescription``: the type and every type it references, sorted by name."""
    top = individual_description(fielddefs, name)
    seen: set[str] = set()
    queue = [f["type"]["nested_type_name"] for f in top["fields"] if f["type"]["nested_type_name"]]
    while queue:
        t = queue.pop()
        if t in seen:
            continue
        seen.add(t)
        d = individual_description(fielddefs, t)
        queue.extend(
            f["type"]["nested_type_name"] for f in d["fields"] if f["type"]["nested_type_name"]
        )
    return {
        "type_description": top,
        "referenced_type_descriptions": [
            individual_description(fielddefs, t) for t in sorted(seen)
        ],
    }


def type_hash(fielddefs: dict[str, Any], name: str) -> str:
    """``RIHS01_<sha256 hex>`` of the type ``name`` (``pkg/msg/Type``)."""
    text = json.dumps(
        type_description(fielddefs, name),
        ensure_ascii=True,
        allow_nan=False,
        indent=None,
        separators=(", ", ": "),
        sort_keys=False,
    )
    return RIHS01_PREFIX + hashlib.sha256(text.encode("utf-8")).hexdigest()
