"""A vectorised protobuf decoder for the log's per-tick messages: the field table from a channel's own schema
(a FileDescriptorSet); messages of the same length as one byte matrix; the first parsed field by field and
every other row with the same keys, length prefixes and varint extents at the same places decoded with the
same column slices. Any valid protobuf decodes (fields in any order, unknown fields skipped, unpacked
repeated fields); only what a GVHC writer writes is fast."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mcap.records import Schema


# ---------------------------------------------------------------------------------- protobuf

# google.protobuf.FieldDescriptorProto.Type numbers
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
_BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = 12, 13, 14, 15, 16, 17, 18
_FIXED_DTYPE = {_DOUBLE: "<f8", _FIXED64: "<u8", _SFIXED64: "<i8", _FLOAT: "<f4", _FIXED32: "<u4",
                _SFIXED32: "<i4"}  # fmt: skip
_VARINT_TYPES = {_INT64, _UINT64, _INT32, _BOOL, _UINT32, _ENUM, _SINT32, _SINT64}


@dataclass(frozen=True)
class ProtoField:
    name: str
    type: int  # FieldDescriptorProto.Type
    repeated: bool
    presence: bool  # proto3 ``optional`` / proto2 optional: absent differs from the default


def proto_fields(schema: Schema) -> dict[int, ProtoField]:
    """field number -> ProtoField of the message ``schema.name`` in the schema's FileDescriptorSet."""
    from google.protobuf import descriptor_pb2

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except Exception as e:  # google.protobuf.message.DecodeError
        raise ValueError(f"schema {schema.name!r} is not a FileDescriptorSet: {e}") from e
    want = schema.name.lstrip(".")
    for file in fds.file:
        for msg in file.message_type:
            if (f"{file.package}.{msg.name}" if file.package else msg.name) != want:
                continue
            proto2 = file.syntax in ("", "proto2")
            return {
                f.number: ProtoField(
                    name=f.name,
                    type=f.type,
                    repeated=f.label == f.LABEL_REPEATED,
                    presence=f.label != f.LABEL_REPEATED and (f.proto3_optional or proto2),
                )
                for f in msg.field
            }
    raise ValueError(f"schema {schema.name!r} does not define message {want!r}")


def _varint(b: bytes, at: int) -> tuple[int, int]:
    """(value, end) of the varint at b[at]."""
    value = shift = 0
    for i in range(at, min(at + 10, len(b))):
        byte = b[i]
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value & 0xFFFFFFFFFFFFFFFF, i + 1
        shift += 7
    raise ValueError("cut or overlong varint")


def _wire_layout(b: bytes) -> tuple[list[tuple[int, int, int, int]], list[int], list[int]]:
    """Parse one message: fields (number, wire type, value start, value end), positions of its key and
    length bytes, positions of its varint value bytes."""
    fields, structure, varints = [], [], []
    at, n = 0, len(b)
    while at < n:
        key, start = _varint(b, at)
        structure.extend(range(at, start))
        number, wire = key >> 3, key & 7
        if number == 0:
            raise ValueError("field number 0")
        if wire == 0:
            _, end = _varint(b, start)
            varints.extend(range(start, end))
        elif wire == 1:
            end = start + 8
        elif wire == 5:
            end = start + 4
        elif wire == 2:
            length, value_at = _varint(b, start)
            structure.extend(range(start, value_at))
            start, end = value_at, value_at + length
        else:
            raise ValueError(f"wire type {wire} (groups are not supported)")
        if end > n:
            raise ValueError("message ends inside a field")
        fields.append((number, wire, start, end))
        at = end
    return fields, structure, varints


def _varint_column(block: np.ndarray) -> np.ndarray:
    """(k, m) bytes of one varint per row -> (k,) uint64."""
    out = np.zeros(len(block), np.uint64)
    for j in range(block.shape[1]):
        out |= (block[:, j] & 0x7F).astype(np.uint64) << np.uint64(7 * j)
    return out


def _from_varint(u: np.ndarray, type_: int) -> np.ndarray:
    if type_ == _BOOL:
        return u != 0
    if type_ in (_UINT64, _UINT32):
        return u if type_ == _UINT64 else u & np.uint64(0xFFFFFFFF)
    if type_ in (_SINT32, _SINT64):
        return (u >> np.uint64(1)).astype(np.int64) ^ -(u & np.uint64(1)).astype(np.int64)
    return u.view(np.int64)  # int32/int64/enum: a negative int32 is sign-extended to 64 bits


def _strings(block: np.ndarray) -> np.ndarray:
    """(k, m) UTF-8 bytes -> (k,) str (few distinct values: decoded once each)."""
    k, m = block.shape
    if m == 0:
        return np.full(k, "", dtype=np.str_)
    uniq, inverse = np.unique(np.ascontiguousarray(block).view(f"V{m}").ravel(), return_inverse=True)
    names = np.array([bytes(u).decode("utf-8", errors="replace") for u in uniq], dtype=np.str_)
    return names[inverse.ravel()]


def _view(block: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """(k, m) bytes -> (k, m / itemsize) numbers, without a copy where numpy can (rows of a matrix)."""
    try:
        return block.view(dtype)
    except ValueError:
        return np.ascontiguousarray(block).view(dtype)


def _group_values(
    mat: np.ndarray, layout: list[tuple[int, int, int, int]], fields: dict[int, ProtoField]
) -> dict[str, np.ndarray]:
    """Decode rows of identical wire layout: field name -> (k, ...) array."""
    k = len(mat)
    values: dict[str, np.ndarray] = {}
    pieces: dict[str, list[np.ndarray]] = {}
    for number, wire, start, end in layout:
        f = fields.get(number)
        if f is None:
            continue  # unknown field: skipped, as protobuf does
        block = mat[:, start:end]
        t = f.type
        if wire == 2 and t == _STRING:
            value = _strings(block)
        elif wire == 2 and t == _BYTES:
            value = block.copy()
        elif wire == 2 and t in _FIXED_DTYPE and f.repeated:  # packed fixed-size numbers
            dtype = np.dtype(_FIXED_DTYPE[t])
            if (end - start) % dtype.itemsize:
                raise ValueError(f"packed field {f.name} of {end - start} bytes")
            value = _view(block, dtype).reshape(k, -1)
        elif wire == 2 and t in _VARINT_TYPES and f.repeated:  # packed varints: rare, row by row
            rows = []
            for row in block:
                b, at, row_values = row.tobytes(), 0, []
                while at < len(b):
                    v, at = _varint(b, at)
                    row_values.append(v)
                rows.append(row_values)
            if len({len(r) for r in rows}) > 1:
                raise ValueError(f"packed field {f.name} has different lengths in one group")
            value = _from_varint(np.array(rows, dtype=np.uint64).reshape(k, -1), t)
        elif (wire == 1 and _FIXED_DTYPE.get(t, "")[-1:] == "8") or (
            wire == 5 and _FIXED_DTYPE.get(t, "")[-1:] == "4"
        ):
            value = _view(block, np.dtype(_FIXED_DTYPE[t]))[:, 0]
        elif wire == 0 and t in _VARINT_TYPES:
            value = _from_varint(_varint_column(block), t)
        else:  # a sub-message, or a wire type that does not fit the field: unknown, as protobuf has it
            continue
        if f.repeated and t not in (_STRING, _BYTES):
            pieces.setdefault(f.name, []).append(value.reshape(k, -1))
        else:
            values[f.name] = value  # a singular field given twice: the last one counts
    for name, parts in pieces.items():
        values[name] = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
    return values


_BATCH = 16384  # messages decoded as one byte matrix at most (bounds the temporary copies)


def decode_protobuf(
    blobs: list[bytes], fields: dict[int, ProtoField]
) -> tuple[dict[str, np.ndarray], set[str]]:
    """Messages -> (field name -> array with one row per message, names that only some messages had).

    A field no message has is left out. One that only some have: NaN (float) on the others if it is
    repeated or has presence, else its default (0, False, ""), as protobuf reads an absent field."""
    n = len(blobs)
    groups: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    lengths = np.fromiter(map(len, blobs), dtype=np.int64, count=n)
    order = np.argsort(lengths, kind="stable")
    cuts = np.flatnonzero(np.diff(lengths[order])) + 1
    batches = (part[i : i + _BATCH] for part in np.split(order, cuts) for i in range(0, len(part), _BATCH))
    for same in batches if n else ():
        size = int(lengths[same[0]])
        mat = np.frombuffer(b"".join([blobs[i] for i in same.tolist()]), np.uint8).reshape(len(same), size)
        left = np.arange(len(same))
        while len(left):
            layout, structure, varints = _wire_layout(mat[left[0]].tobytes())
            sub = mat if len(left) == len(mat) else mat[left]
            ok = np.ones(len(left), bool)
            if structure:
                ok &= (sub[:, structure] == sub[0, structure]).all(axis=1)
            if varints:
                ok &= ((sub[:, varints] ^ sub[0, varints]) & 0x80 == 0).all(axis=1)
            every = bool(ok.all())
            groups.append((same[left[ok]], _group_values(sub if every else sub[ok], layout, fields)))
            left = left[~ok]
    by_name = {f.name: f for f in fields.values()}
    out: dict[str, np.ndarray] = {}
    partial: set[str] = set()
    for number in sorted(fields):
        name = fields[number].name
        parts = [(rows, values[name]) for rows, values in groups if name in values]
        if not parts:
            continue
        shapes = {v.shape[1:] for _, v in parts}
        if len(shapes) > 1:
            raise ValueError(f"field {name} has different lengths: {sorted(s[0] for s in shapes if s)}")
        covered = sum(len(rows) for rows, _ in parts)
        f = by_name[name]
        if covered == n:
            arr = np.empty((n, *shapes.pop()), dtype=np.result_type(*(v for _, v in parts)))
        elif f.repeated or f.presence:
            arr = np.full((n, *shapes.pop()), np.nan)
            partial.add(name)
        else:
            arr = np.zeros((n, *shapes.pop()), dtype=np.result_type(*(v for _, v in parts)))
        for rows, v in parts:
            first = int(rows[0])
            if int(rows[-1]) - first + 1 == len(rows):  # consecutive messages (ascending: stable sort)
                arr[first : first + len(rows)] = v
            else:
                arr[rows] = v
        out[name] = arr
    return out, partial


# ---------------------------------------------------------------------------------- channels
