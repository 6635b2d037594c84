"""JSON Schemas of the wire messages, as embedded in MCAP channels and committed under schemas/json/.

The schema describes the logical message (field names, types, array dtypes and shapes via
`x-dtype` / `x-shape`); the bytes on the wire are the `hiermap-codec/1` layout of `schemas.codec`.
"""

from __future__ import annotations

import json
import math
from typing import Any

from schemas.base import WireMessage
from schemas.codec import CODEC_NAME


def json_schema_of(cls: type[WireMessage]) -> dict[str, Any]:
    schema = cls.model_json_schema()
    schema["title"] = cls.SCHEMA_ID
    schema["$id"] = f"urn:{cls.SCHEMA_ID}"
    schema["x-encoding"] = CODEC_NAME
    _strip_nonfinite_defaults(schema)
    return schema


def _strip_nonfinite_defaults(node: Any) -> None:
    """JSON has no NaN: a NaN/inf default becomes the string `x-default` (e.g. energy)."""
    if isinstance(node, dict):
        d = node.get("default")
        if isinstance(d, float) and not math.isfinite(d):
            node["x-default"] = str(node.pop("default"))
        for v in node.values():
            _strip_nonfinite_defaults(v)
    elif isinstance(node, list):
        for v in node:
            _strip_nonfinite_defaults(v)


def json_schema_bytes(cls: type[WireMessage]) -> bytes:
    """Canonical text (sorted keys, 2-space indent, trailing newline) of `json_schema_of(cls)`."""
    return (json.dumps(json_schema_of(cls), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def file_name(cls: type[WireMessage]) -> str:
    return f"{cls.SCHEMA}.v{cls.VERSION}.json"
