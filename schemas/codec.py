"""The hiermap binary codec: compact, exact, validated bytes for every `WireMessage`.

Layout (all little-endian), version 1:

    offset 0   4 bytes   magic b"HMW1"
    offset 4   uint32    H = length of the header
    offset 8   H bytes   header, UTF-8 JSON: {"s": "<schema id>", "f": {scalar fields},
                         "a": [[name, dtype, [shape...]], ...]}   (one entry per present array)
    then       payload   each array's raw C-order bytes in header order, each starting on an
                         8-byte boundary (zero padding); bytes fields are "|u1" arrays

Floats in the header use Python's shortest round-trip repr (NaN/Infinity spelled as JSON5), so
scalars and arrays round-trip bit-exact. `decode` checks magic, header, schema id, dtypes, shapes,
symbol consistency, caps and finiteness (the rules of `schemas.fields`) and raises only
`DecodeError`, whose message names the field and the value. It then builds the message with
`model_construct` (no second pydantic pass): about 20 µs per 361-beam frame (docs/wire.md).
"""

from __future__ import annotations

import struct
from typing import Any, TypeVar

import numpy as np
from pydantic_core import from_json, to_json

from schemas.base import WireMessage
from schemas.checks import check_arrays, check_scalar
from schemas.errors import DecodeError, MessageError
from schemas.fields import DEFAULT_MAX_STR, NAME_RE
from schemas.messages import BY_SCHEMA_ID

MAGIC = b"HMW1"
CODEC_NAME = "hiermap-codec/1"
MAX_MESSAGE_BYTES = 64 * 2**20
MAX_HEADER_BYTES = 64 * 2**10
_U32 = struct.Struct("<I")
_DTYPES = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8"), "<i8": np.dtype("<i8"), "|u1": np.dtype("|u1")}
M = TypeVar("M", bound=WireMessage)
_setattr = object.__setattr__


def _pad(n: int) -> int:
    return (-n) % 8


def encode(msg: WireMessage) -> bytes:
    """Serialize a message to codec bytes (see the module docstring for the layout)."""
    cls = type(msg)
    spec = cls._spec
    values = msg.__dict__
    scalars: dict[str, Any] = {}
    blobs: list[bytes] = []
    descr: list[list[Any]] = []
    for s in spec.scalars:
        v = values[s.name]
        if s.kind == "bytes":
            descr.append([s.name, "|u1", [len(v)]])
            blobs.append(v)
        else:
            scalars[s.name] = v
    for name, a_spec in spec.arrays:
        a = values[name]
        if a is None:
            continue
        descr.append([name, a_spec.np_dtype.str, list(a.shape)])
        blobs.append(np.ascontiguousarray(a).tobytes())
    header = to_json({"s": cls.SCHEMA_ID, "f": scalars, "a": descr}, inf_nan_mode="constants")
    parts = [MAGIC, _U32.pack(len(header)), header, b"\0" * _pad(8 + len(header))]
    for blob in blobs:
        parts.append(blob)
        parts.append(b"\0" * _pad(len(blob)))
    out = b"".join(parts)
    if len(out) > MAX_MESSAGE_BYTES:
        raise MessageError(
            f"{cls.__name__}: encoded size {len(out)} bytes exceeds the cap {MAX_MESSAGE_BYTES}"
        )
    return out


def _header(data: bytes, expected: str) -> tuple[dict[str, Any], int]:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"{expected}: payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise DecodeError(f"{expected}: payload of {len(data)} bytes exceeds the cap {MAX_MESSAGE_BYTES}")
    if len(data) < 8 or data[:4] != MAGIC:
        raise DecodeError(
            f"{expected}: not a hiermap codec payload (first bytes {bytes(data[:8])!r}, "
            f"expected magic {MAGIC!r}); is the publisher speaking {CODEC_NAME}?"
        )
    (hlen,) = _U32.unpack_from(data, 4)
    if hlen > MAX_HEADER_BYTES or 8 + hlen > len(data):
        raise DecodeError(
            f"{expected}: header length {hlen} does not fit a payload of {len(data)} bytes (truncated?)"
        )
    try:
        header = from_json(data[8 : 8 + hlen], allow_inf_nan=True)
    except ValueError as exc:
        raise DecodeError(f"{expected}: header is not valid JSON ({exc})") from None
    if (
        not isinstance(header, dict)
        or not isinstance(header.get("f"), dict)
        or not isinstance(header.get("a"), list)
        or not isinstance(header.get("s"), str)
    ):
        raise DecodeError(
            f"{expected}: header must be an object with 's', 'f' and 'a', got {str(header)[:60]}"
        )
    return header, 8 + hlen


def decode(data: bytes, cls: type[M]) -> M:
    """Parse and validate codec bytes as message class `cls`; raises `DecodeError` only."""
    header, pos = _header(data, cls.__name__)
    if header["s"] != cls.SCHEMA_ID:
        raise DecodeError(f"{cls.__name__}: schema {header['s']!r} is not the expected {cls.SCHEMA_ID!r}")
    return _build(cls, header, data, pos)


def decode_any(data: bytes, encoding: str | None = None) -> WireMessage:
    """Decode a payload whose class is named by `encoding` (a Zenoh encoding string like
    `application/octet-stream;hiermap.Frame/1`, or a bare schema id) or, when the encoding names no
    schema (None, "", "application/octet-stream"), by the payload's own header."""
    schema_id = None
    if encoding and (";" in encoding or encoding.startswith("hiermap.")):
        schema_id = encoding.rsplit(";", 1)[-1].strip()
        if schema_id not in BY_SCHEMA_ID:
            raise DecodeError(f"encoding: unknown schema {schema_id!r} (known: {sorted(BY_SCHEMA_ID)})")
    header, pos = _header(data, schema_id or "payload")
    if schema_id is None:
        schema_id = header["s"]
        if schema_id not in BY_SCHEMA_ID:
            raise DecodeError(
                f"payload: unknown schema {str(schema_id)[:60]!r} (known: {sorted(BY_SCHEMA_ID)})"
            )
    elif header["s"] != schema_id:
        raise DecodeError(
            f"payload: schema {str(header['s'])[:60]!r} does not match the encoding {schema_id!r}"
        )
    return _build(BY_SCHEMA_ID[schema_id], header, data, pos)


_Plan = tuple[str, Any, int, Any, Any, Any]  # name, spec, fast kind, ge, le, extra (see _scalar_plan)
_Blob = tuple[str, int, Any, int, bool]  # dtype str, ndim, spec, item size, is a bytes field
_BlobTable = tuple[dict[str, Any], dict[str, _Blob], frozenset[str], tuple[_Plan, ...], tuple[str, ...]]
_BLOBS: dict[type, _BlobTable] = {}
_FAST_FLOAT, _FAST_INT, _FAST_BOOL, _FAST_CHOICE, _FAST_STR, _SLOW = range(6)
_INF = float("inf")
_I64 = 2**63
_GOOD_NAMES: set[str] = set()  # name-rule strings already accepted (vehicle, service: a handful)
_GOOD_NAMES_MAX = 4096


def _scalar_plan(sc: Any) -> _Plan:
    """How `_build` checks one scalar field: a fast kind whose inline test accepts exactly the values
    `check_scalar` accepts unchanged (anything else goes to `check_scalar`, which decides and raises
    its own error), so the validation and the decoded values are the same, only cheaper."""
    k = sc.kind
    if k == "float":
        return sc.name, sc, _FAST_FLOAT, sc.ge, sc.le, None
    if k == "int":
        return sc.name, sc, _FAST_INT, sc.ge, sc.le, None
    if k == "bool":
        return sc.name, sc, _FAST_BOOL, None, None, None
    if k in ("str", "lit"):
        limit = sc.max_len or DEFAULT_MAX_STR
        if sc.choices is not None:
            ok = frozenset(c for c in sc.choices if len(c) <= limit and _name_ok(sc, c))
            return sc.name, sc, _FAST_CHOICE, None, None, ok
        return sc.name, sc, _FAST_STR, None, None, limit
    return sc.name, sc, _SLOW, None, None, None


def _name_ok(sc: Any, v: str) -> bool:
    rule = sc.name_rule
    if rule is None or v in _GOOD_NAMES:
        return True
    ok = (v == "" and rule.allow_empty) or NAME_RE.match(v) is not None
    if ok and v and len(_GOOD_NAMES) < _GOOD_NAMES_MAX:  # "" depends on allow_empty: never cached
        _GOOD_NAMES.add(v)
    return ok


def _blob_table(cls: type[WireMessage]) -> _BlobTable:
    """Per class: field-order template, payload entries name -> (dtype str, ndim, spec, item size, is a
    bytes field), scalar names, scalar check plan, bytes field names."""
    table = _BLOBS.get(cls)
    if table is None:
        spec = cls._spec
        blobs: dict[str, _Blob] = {}
        for n, a in spec.arrays:
            blobs[n] = (a.np_dtype.str, len(a.shape), a, a.np_dtype.itemsize, False)
        blobs.update({sc.name: ("|u1", 1, sc, 1, True) for sc in spec.scalars if sc.kind == "bytes"})
        scalars = frozenset(sc.name for sc in spec.scalars if sc.kind != "bytes")
        plan = tuple(_scalar_plan(sc) for sc in spec.scalars if sc.kind != "bytes")
        bytes_names = tuple(sc.name for sc in spec.scalars if sc.kind == "bytes")
        table = _BLOBS[cls] = (dict.fromkeys(cls.model_fields), blobs, scalars, plan, bytes_names)
    return table


def _build(cls: type[M], header: dict[str, Any], data: bytes, pos: int) -> M:
    owner = cls.__name__
    spec = cls._spec
    template, blobs, scalar_names, plan, bytes_names = _blob_table(cls)
    fields = header["f"]
    if not fields.keys() <= scalar_names:
        extra = sorted(str(k)[:40] for k in fields.keys() - scalar_names)
        raise DecodeError(f"{owner}: unknown scalar field {extra[0]!r} in the header")
    values = dict(template)
    for name, sc, fast, ge, le, extra_rule in plan:
        if name in fields:
            v = fields[name]
            t = type(v)
            if fast == _FAST_FLOAT:
                ok = t is float and -_INF < v < _INF and (ge is None or v >= ge) and (le is None or v <= le)
            elif fast == _FAST_INT:
                ok = t is int and -_I64 <= v < _I64 and (ge is None or v >= ge) and (le is None or v <= le)
            elif fast == _FAST_BOOL:
                ok = t is bool
            elif fast == _FAST_CHOICE:
                ok = t is str and v in extra_rule
            elif fast == _FAST_STR:
                ok = t is str and len(v) <= extra_rule and _name_ok(sc, v)
            else:
                ok = False
            values[name] = v if ok else check_scalar(owner, sc, v, DecodeError)
        elif sc.required:
            raise DecodeError(f"{owner}.{name}: required field is missing")
        else:
            values[name] = sc.default
    pos += _pad(pos)
    size = len(data)
    seen: set[str] = set()
    for entry in header["a"]:
        if type(entry) is not list or len(entry) != 3:
            raise DecodeError(f"{owner}: bad array descriptor {str(entry)[:60]}")
        name, dt, shape = entry
        known = blobs.get(name) if type(name) is str else None
        if known is None:
            raise DecodeError(f"{owner}.{str(name)[:40]}: unknown array field")
        if name in seen:
            raise DecodeError(f"{owner}.{name}: array appears twice")
        seen.add(name)
        want_dt, ndim, field_spec, itemsize, is_bytes = known
        if dt != want_dt:
            shown = repr(str(dt)[:20]) if dt not in _DTYPES else dt
            raise DecodeError(f"{owner}.{name}: dtype {shown} is not the required {np.dtype(want_dt).name}")
        if type(shape) is not list or len(shape) != ndim:
            raise DecodeError(f"{owner}.{name}: shape {str(shape)[:60]} must be a list of {ndim} lengths")
        count = 1
        for n in shape:
            if type(n) is not int or not 0 <= n <= 2**31:
                raise DecodeError(f"{owner}.{name}: bad shape {str(shape)[:60]}")
            count *= n
        nbytes = count * itemsize
        if pos + nbytes > size:
            raise DecodeError(
                f"{owner}.{name}: needs {nbytes} bytes at offset {pos} of a {size}-byte payload (truncated?)"
            )
        if is_bytes:
            values[name] = check_scalar(owner, field_spec, bytes(data[pos : pos + nbytes]), DecodeError)
        else:
            arr = np.frombuffer(data, dt, count, pos)  # a read-only view of the payload: no copy
            values[name] = arr if ndim == 1 else arr.reshape(shape)
        pos += nbytes + (-nbytes) % 8
    for name in bytes_names:
        if name not in seen:
            raise DecodeError(f"{owner}.{name}: required bytes field is missing")
    dims = check_arrays(owner, spec, cls.DIM_CAPS, values, DecodeError, built=True)
    if pos != size:
        raise DecodeError(f"{owner}: {size - pos} trailing bytes after the last array")
    try:
        cls.cross_check(values, dims, DecodeError)
    except DecodeError:
        raise
    except MessageError as exc:  # a cross check that raised the construction error type
        raise DecodeError(str(exc)) from None
    return _construct(cls, values)


def _construct(cls: type[M], values: dict[str, Any]) -> M:
    """`model_construct` without its per-field alias handling: every field is present and valid."""
    m = cls.__new__(cls)
    _setattr(m, "__dict__", values)
    _setattr(m, "__pydantic_fields_set__", set(values))
    _setattr(m, "__pydantic_extra__", None)
    _setattr(m, "__pydantic_private__", None)
    return m


def encoding_string(cls: type[WireMessage]) -> str:
    """The Zenoh encoding for a message class: `application/octet-stream;<schema id>`."""
    return f"application/octet-stream;{cls.SCHEMA_ID}"
