"""The services' view of the wire contract: bytes + Zenoh encoding ⇄ typed `schemas` messages.

`decode` first compares the schema id carried in the encoding (`application/octet-stream;
hiermap.Frame/1`) with the class the key expects, so a wrong message type or a wrong version is
rejected as `WrongSchema` without parsing; then `schemas.codec.decode` checks the bytes (sizes,
dtypes, finiteness) and raises `DecodeError`. `Invalid` is what a stage's own checks raise.
"""

from __future__ import annotations

import json
from typing import Any, TypeVar

from hiermap.errors import InputError
from schemas import codec
from schemas.base import WireMessage

M = TypeVar("M", bound=WireMessage)


class WrongSchema(InputError):
    """The encoding names another schema or version than the key carries."""


class Invalid(InputError):
    """A well-formed message that breaks a stage rule (wrong vehicle, beam count, …)."""


def encode(msg: WireMessage) -> tuple[bytes, str]:
    return codec.encode(msg), codec.encoding_string(type(msg))


def decode(payload: bytes, encoding: str, cls: type[M]) -> M:
    schema = encoding.rsplit(";", 1)[-1].strip() if ";" in encoding else ""
    if schema and schema != cls.SCHEMA_ID:
        raise WrongSchema(f"encoding schema {schema[:60]!r} is not the expected {cls.SCHEMA_ID!r}")
    return codec.decode(payload, cls)


def encode_json(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=str).encode()
