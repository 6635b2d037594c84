"""Peek at codec bytes without decoding them: the framing and the header scalars a journal indexes by.

`peek(payload, cls)` checks what the recorder needs to file a payload under its key and seq and to
serve it back unchanged: the `hiermap-codec/1` framing of `schemas.codec` (magic, header length,
header JSON with "s"/"f"/"a", the schema id of `cls`, and a payload length that is exactly the
header plus the arrays its descriptors announce, each 8-byte aligned) and the scalars `seq` (int >= 0),
`vehicle` (str) and, when the class has one, `stamp_s` (a finite float >= 0, an MCAP log time). It does
not look at the array values (NaN, ranges, caps) nor at the other scalars: that is `codec.decode`'s
full validation, which every consumer applies. About 3 µs for a frame against ~25 µs for a decode.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from pydantic_core import from_json

from schemas.base import WireMessage
from schemas.codec import MAGIC, MAX_HEADER_BYTES, MAX_MESSAGE_BYTES
from schemas.errors import DecodeError

_U32 = struct.Struct("<I")
_ITEMSIZE = {"<f4": 4, "<f8": 8, "<i8": 8, "|u1": 1}


def peek(payload: bytes, cls: type[WireMessage]) -> dict[str, Any]:
    """The header scalars ("f") of `payload` once its framing is checked as a `cls` message; raises
    `DecodeError` (naming the class and what is wrong) for anything else."""
    owner = cls.__name__
    size = len(payload)
    if size > MAX_MESSAGE_BYTES or size < 8 or payload[:4] != MAGIC:
        raise DecodeError(f"{owner}: not a hiermap codec payload (first bytes {bytes(payload[:8])!r})")
    (hlen,) = _U32.unpack_from(payload, 4)
    if hlen > MAX_HEADER_BYTES or 8 + hlen > size:
        raise DecodeError(f"{owner}: header length {hlen} does not fit a payload of {size} bytes")
    try:
        header = from_json(payload[8 : 8 + hlen], allow_inf_nan=True)
    except ValueError as exc:
        raise DecodeError(f"{owner}: header is not valid JSON ({exc})") from None
    fields = header.get("f") if type(header) is dict else None
    arrays = header.get("a") if type(header) is dict else None
    if type(fields) is not dict or type(arrays) is not list:
        raise DecodeError(f"{owner}: header must be an object with 's', 'f' and 'a'")
    if header.get("s") != cls.SCHEMA_ID:
        raise DecodeError(f"{owner}: schema {str(header.get('s'))[:60]!r} is not {cls.SCHEMA_ID!r}")
    pos = 8 + hlen + (-(8 + hlen)) % 8
    for entry in arrays:
        try:
            _name, dtype, shape = entry
            count = math.prod(shape) if all(type(n) is int and 0 <= n <= 2**31 for n in shape) else -1
            nbytes = count * _ITEMSIZE[dtype]
        except (TypeError, ValueError, KeyError):
            raise DecodeError(f"{owner}: bad array descriptor {str(entry)[:60]}") from None
        if nbytes < 0:
            raise DecodeError(f"{owner}: bad array shape {str(shape)[:60]}")
        pos += nbytes + (-nbytes) % 8
    if pos != size:
        raise DecodeError(f"{owner}: the arrays need {pos} bytes, the payload has {size} (truncated?)")
    seq, vehicle = fields.get("seq"), fields.get("vehicle")
    if type(seq) is not int or seq < 0:
        raise DecodeError(f"{owner}.seq: {str(seq)[:40]} is not an integer >= 0")
    if type(vehicle) is not str:
        raise DecodeError(f"{owner}.vehicle: {str(vehicle)[:40]} is not a name")
    if "stamp_s" in cls.model_fields:
        stamp = fields.get("stamp_s")
        if type(stamp) not in (float, int) or not 0 <= stamp < math.inf:
            raise DecodeError(f"{owner}.stamp_s: {str(stamp)[:40]} is not a finite time >= 0 s")
    return fields
