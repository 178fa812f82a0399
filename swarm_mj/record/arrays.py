"""Exact arrays as protobuf: the binary encoding of ``/swarm/step``.

A message is a fixed set of named arrays (and groups of them, e.g. ``reward_terms``), each
a packed repeated protobuf field holding the array's raw little-endian bytes: the values
exactly, with no text conversion, and readable by any protobuf tool (Foxglove plots
``/swarm/step.rewards[0]``). The layout (field numbers, dtypes and shapes) is fixed by the
first message and stored twice: as the channel's protobuf schema (a FileDescriptorSet) and,
for this package's reader, as JSON in the channel's ``swarm_mj.layout`` metadata.

    layout = Layout.of("swarm_mj.Step", first_message)
    data = layout.encode(message)          # bytes
    layout.decode(data) == message         # arrays equal, dtypes kept
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from google.protobuf import descriptor_pb2

from swarm_mj.errors import UserError

LAYOUT_KEY = "swarm_mj.layout"
"""Channel metadata key of the layout (JSON)."""

_F = descriptor_pb2.FieldDescriptorProto
_WIRE = {
    "f8": ("<f8", _F.TYPE_DOUBLE),
    "f4": ("<f4", _F.TYPE_FLOAT),
    "i8": ("<i8", _F.TYPE_SFIXED64),
    "i4": ("<i4", _F.TYPE_SFIXED32),
    "u8": ("<u8", _F.TYPE_FIXED64),
    "u4": ("<u4", _F.TYPE_FIXED32),
    "b1": ("|b1", _F.TYPE_BOOL),  # packed bools are one byte each, 0 or 1: numpy's layout
}
_WIDEN = {"i1": "i4", "i2": "i4", "u1": "u4", "u2": "u4", "f2": "f4"}
"""Smaller numbers travel widened (exactly) and are narrowed back on reading."""


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def _proto_name(key: str, taken: set[str]) -> str:
    name = re.sub(r"\W", "_", key)
    if not name or name[0].isdigit():
        name = "f_" + name
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


@dataclass
class Field:
    key: str
    number: int
    dtype: str = ""
    """The array's dtype (``np.dtype.str``); empty for a group."""
    shape: tuple[int, ...] = ()
    group: Layout | None = None

    def __post_init__(self):
        self.tag = _varint((self.number << 3) | 2)  # every field is length-delimited
        if self.group is None:
            kind = np.dtype(self.dtype).str[1:]
            self.wire = np.dtype(_WIRE[_WIDEN.get(kind, kind)][0])
            self.head = self.tag + _varint(self.wire.itemsize * int(np.prod(self.shape)))


@dataclass
class Layout:
    """Named arrays (and groups of them) of fixed dtypes and shapes, as one protobuf message."""

    name: str
    fields: list[Field] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._by_number = {f.number: f for f in self.fields}
        # None until the first encode; False where nested groups rule out the fast path
        self._fast: _Fast | Literal[False] | None = None

    @classmethod
    def of(cls, name: str, message: dict[str, Any]) -> Layout:
        """The layout of ``message``: every non-None value, in order; dicts become groups."""
        fields = []
        for number, (key, value) in enumerate(message.items(), start=1):
            if isinstance(value, dict):
                fields.append(Field(key, number, group=cls.of(f"{name}.{key}", value)))
            elif value is not None:
                array = np.asarray(value)
                kind = array.dtype.str[1:]
                if _WIDEN.get(kind, kind) not in _WIRE:
                    raise TypeError(f"{name}.{key}: arrays of {array.dtype} cannot be logged")
                fields.append(Field(key, number, array.dtype.str, array.shape))
        return cls(name, fields)

    # --- the file's copy ------------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps(self._plain())

    def _plain(self) -> dict:
        return {
            "name": self.name,
            "fields": [
                {"key": f.key, "number": f.number, "group": f.group._plain()}
                if f.group
                else {"key": f.key, "number": f.number, "dtype": f.dtype, "shape": list(f.shape)}
                for f in self.fields
            ],
        }

    @classmethod
    def from_json(cls, text: str) -> Layout:
        return cls._from_plain(json.loads(text))

    @classmethod
    def _from_plain(cls, plain: dict) -> Layout:
        fields = []
        for f in plain["fields"]:
            if "group" in f:
                fields.append(Field(f["key"], f["number"], group=cls._from_plain(f["group"])))
            else:
                fields.append(Field(f["key"], f["number"], f["dtype"], tuple(f["shape"])))
        return cls(plain["name"], fields)

    def schema(self) -> bytes:
        """The protobuf schema: a FileDescriptorSet with this message (and its groups)."""
        package, _, message = self.name.rpartition(".")
        file = descriptor_pb2.FileDescriptorProto(
            name=f"{self.name}.proto", package=package, syntax="proto3"
        )
        file.message_type.append(self._descriptor(message))
        return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()

    def _descriptor(self, message: str) -> descriptor_pb2.DescriptorProto:
        out = descriptor_pb2.DescriptorProto(name=message)
        taken: set[str] = set()
        for f in self.fields:
            proto = out.field.add(
                name=_proto_name(f.key, taken), number=f.number, label=_F.LABEL_REPEATED
            )
            proto.json_name = f.key
            if f.group is not None:
                nested = f.group._descriptor(_proto_name(f.key, set()).title().replace("_", ""))
                out.nested_type.append(nested)
                proto.label = _F.LABEL_OPTIONAL
                proto.type = _F.TYPE_MESSAGE
                proto.type_name = nested.name
            else:
                proto.type = _WIRE[f.wire.str[1:]][1]
                proto.options.packed = True
        return out

    # --- messages ---------------------------------------------------------------------------
    def encode(self, message: dict[str, Any]) -> bytes:
        """``message`` as bytes; None values are left out (read back as None).

        Every array has a fixed place in a preallocated message (the layout fixes every
        length), so encoding is one copy per array into it; a top-level field that is None
        in some messages (``final_obs``) is kept apart and appended when present.
        """
        if self._fast is None:
            nested = any(g.group for f in self.fields if f.group for g in f.group.fields)
            self._fast = False if nested else _Fast(self)
        fast = self._fast
        if not fast:
            return self._encode(message)
        try:
            for top, sub, view, dtype, shape in fast.plan:
                value = message[top] if sub is None else message[top][sub]
                if getattr(value, "dtype", None) != dtype or value.shape != shape:
                    return self._encode(message)
                view[...] = value
        except (KeyError, TypeError, AttributeError):  # a None or a missing array
            return self._encode(message)
        parts = [fast.fixed.tobytes()]
        for key, buffer, view, dtype, shape in fast.optional:
            value = message.get(key)
            if value is None:
                continue
            if getattr(value, "dtype", None) != dtype or value.shape != shape:
                return self._encode(message)
            view[...] = value
            parts.append(buffer.tobytes())
        return b"".join(parts)

    def _encode(self, message: dict[str, Any]) -> bytes:
        """The general path: any field may be None; dtypes are checked and widened."""
        parts: list[bytes] = []
        for f in self.fields:
            value = message.get(f.key)
            if value is None:
                continue
            if f.group is not None:
                body = f.group._encode(value)
                parts += (f.tag, _varint(len(body)), body)
                continue
            array = np.asarray(value)
            if array.dtype != f.wire or array.shape != f.shape:
                array = self._convert(f, array)
            parts += (f.head, array.tobytes())
        return b"".join(parts)

    def _convert(self, f: Field, array: np.ndarray) -> np.ndarray:
        if array.shape != f.shape or not np.can_cast(array.dtype, f.dtype, "safe"):
            raise UserError(
                f"{self.name}.{f.key}: got an array of {array.dtype} {list(array.shape)}, but this "
                f"recording's first message fixed {np.dtype(f.dtype)} {list(f.shape)}: log every "
                "step with the same shapes and dtypes (one writer per env config)"
            )
        return array.astype(f.wire)

    def decode(self, data: bytes) -> dict[str, Any]:
        """The message: arrays of the logged dtype and shape (0-d ones as Python numbers);
        fields that were left out are None."""
        out: dict[str, Any] = {f.key: None for f in self.fields}
        pos, end = 0, len(data)
        while pos < end:
            tag, pos = _read_varint(data, pos)
            size, pos = _read_varint(data, pos)
            f = self._by_number.get(tag >> 3)
            chunk = data[pos : pos + size]
            pos += size
            if f is None or tag & 7 != 2:
                continue  # a field this layout does not know: skipped, as protobuf does
            if f.group is not None:
                out[f.key] = f.group.decode(chunk)
                continue
            array = np.frombuffer(chunk, dtype=f.wire).reshape(f.shape)
            array = array.astype(f.dtype)  # a writable copy, in the logged dtype
            out[f.key] = array.item() if array.ndim == 0 else array
        for f in self.fields:  # a group with every member left out is still a group
            if f.group is not None and out[f.key] is None:
                out[f.key] = {g.key: None for g in f.group.fields}
        return out


OPTIONAL = ("final_obs",)
"""Top-level fields that only some messages hold."""


class _Fast:
    """A layout's preallocated message: tags, lengths and a numpy view per array, at fixed
    offsets in one buffer (and a small buffer per optional field)."""

    def __init__(self, layout: Layout):
        pieces: list[tuple[str, str | None, Field] | bytes] = []
        self.optional = []
        for f in layout.fields:
            if f.key in OPTIONAL and f.group is None:
                buffer = np.frombuffer(f.head + bytes(f.wire.itemsize * _size(f)), np.uint8).copy()
                view = np.ndarray(f.shape, f.wire, buffer=buffer, offset=len(f.head))
                self.optional.append((f.key, buffer, view, np.dtype(f.dtype), f.shape))
            elif f.group is not None:
                members = [g for g in f.group.fields if g.group is None]
                body = sum(len(g.head) + g.wire.itemsize * _size(g) for g in members)
                pieces.append(f.tag + _varint(body))
                for g in members:
                    pieces += [g.head, (f.key, g.key, g)]
            else:
                pieces += [f.head, (f.key, None, f)]
        size = sum(
            len(p) if isinstance(p, bytes) else p[2].wire.itemsize * _size(p[2]) for p in pieces
        )
        self.fixed = np.zeros(size, np.uint8)
        self.plan = []
        at = 0
        for p in pieces:
            if isinstance(p, bytes):
                self.fixed[at : at + len(p)] = np.frombuffer(p, np.uint8)
                at += len(p)
                continue
            top, sub, f = p
            view = np.ndarray(f.shape, f.wire, buffer=self.fixed, offset=at)
            self.plan.append((top, sub, view, np.dtype(f.dtype), f.shape))
            at += f.wire.itemsize * _size(f)


def _size(f: Field) -> int:
    return int(np.prod(f.shape, dtype=np.int64))
