"""Field descriptors of the wire messages and the one validator that every path runs.

A message field is either a scalar (int, float, bool, str, `Literal[...]` of str, bytes,
`dict[str, int]`) or a numpy array described by `Arr(dtype, shape, ...)` in its `Annotated`
metadata. Shapes use symbols (`("d",)`, `("n", 3)`): one symbol has one length across all arrays of a
message, which is how the codec checks consistency (an eigenspace basis is d x lambda with the same d
as the mean). Caps on symbols (`DIM_CAPS`) bound sizes. Floats must be finite unless marked
`NonFinite(...)`.

The checks themselves live in `schemas.checks`; message construction runs them (raising
`MessageError`) and `schemas.codec.decode` runs them on received fields before building the model
(raising `DecodeError`), so both paths enforce the same rules.
"""

from __future__ import annotations

import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import annotated_types
import numpy as np
from pydantic_core import core_schema

NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
DTYPES = {"float32": "<f4", "float64": "<f8", "int64": "<i8", "uint8": "|u1"}
_JSON_ITEM = {"f": {"type": "number"}, "i": {"type": "integer"}, "u": {"type": "integer"}}
DEFAULT_MAX_STR = 256
DEFAULT_MAX_DIM = 1_000_000


@dataclass(frozen=True)
class Arr:
    """A numpy array field: dtype name (float32/float64/int64/uint8), shape of ints and symbols,
    whether NaN / +-inf elements are allowed, optional element bounds, optional (None) or not."""

    dtype: str
    shape: tuple[int | str, ...]
    nan: bool = False
    inf: bool = False
    ge: float | None = None
    le: float | None = None
    optional: bool = False
    np_dtype: np.dtype = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "np_dtype", np.dtype(DTYPES[self.dtype]))

    def coerce(self, value: Any) -> np.ndarray | None:
        if value is None:
            if self.optional:
                return None
            raise ValueError("array required, got None")
        arr = np.asarray(value)
        if arr.dtype != self.np_dtype:
            if arr.dtype.kind not in "fiub":
                raise ValueError(f"expected a {self.dtype} array, got dtype {arr.dtype}")
            if arr.dtype.kind == "f" and self.np_dtype.kind in "iu":
                raise ValueError(f"expected a {self.dtype} array, got floating dtype {arr.dtype}")
            arr = arr.astype(self.np_dtype)
        return np.ascontiguousarray(arr)

    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        return core_schema.no_info_plain_validator_function(
            self.coerce,
            serialization=core_schema.plain_serializer_function_ser_schema(
                lambda a: None if a is None else a.tolist(), when_used="json"
            ),
        )

    def __get_pydantic_json_schema__(self, schema: Any, handler: Any) -> dict[str, Any]:
        node: dict[str, Any] = dict(_JSON_ITEM[self.np_dtype.kind])
        for dim in reversed(self.shape):
            node = {"type": "array", "items": node}
            if isinstance(dim, int):
                node["minItems"] = node["maxItems"] = dim
        node["x-dtype"] = self.dtype
        node["x-shape"] = list(self.shape)
        if self.optional:
            return {"anyOf": [node, {"type": "null"}]}
        return node


@dataclass(frozen=True)
class NonFinite:
    """Marks a float field where NaN and/or +-inf are legal values (e.g. an energy not computed)."""

    nan: bool = True
    inf: bool = False


@dataclass(frozen=True)
class Name:
    """Marks a str field holding a vehicle/service name `[A-Za-z0-9_-]+` (or empty if allowed)."""

    allow_empty: bool = False


@dataclass
class ScalarSpec:
    name: str
    kind: str  # int | float | bool | str | lit | bytes | dict
    required: bool
    default: Any = None
    ge: float | None = None
    le: float | None = None
    max_len: int | None = None
    choices: frozenset[str] | None = None
    nonfinite: NonFinite | None = None
    name_rule: Name | None = None


@dataclass
class MessageSpec:
    scalars: list[ScalarSpec]
    arrays: list[tuple[str, Arr]]
    by_name: dict[str, ScalarSpec]
    array_names: frozenset[str]


def _kind(annotation: Any) -> tuple[str, frozenset[str] | None]:
    origin = typing.get_origin(annotation)
    if origin is Literal:
        return "lit", frozenset(typing.get_args(annotation))
    if origin is dict:
        return "dict", None
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"unsupported optional scalar {annotation}")
    for t, k in ((bool, "bool"), (int, "int"), (float, "float"), (str, "str"), (bytes, "bytes")):
        if annotation is t:
            return k, None
    raise TypeError(f"unsupported field type {annotation}")


def build_spec(model_fields: dict[str, Any]) -> MessageSpec:
    """Read a pydantic model's fields into the codec's flat description."""
    scalars: list[ScalarSpec] = []
    arrays: list[tuple[str, Arr]] = []
    for name, fi in model_fields.items():
        arr = next((m for m in fi.metadata if isinstance(m, Arr)), None)
        if arr is not None:
            arrays.append((name, arr))
            continue
        kind, choices = _kind(fi.annotation)
        spec = ScalarSpec(
            name, kind, fi.is_required(), None if fi.is_required() else fi.get_default(), choices=choices
        )
        for m in fi.metadata:
            if isinstance(m, annotated_types.Ge):
                spec.ge = m.ge
            elif isinstance(m, annotated_types.Le):
                spec.le = m.le
            elif isinstance(m, annotated_types.MaxLen):
                spec.max_len = m.max_length
            elif isinstance(m, NonFinite):
                spec.nonfinite = m
            elif isinstance(m, Name):
                spec.name_rule = m
        scalars.append(spec)
    return MessageSpec(scalars, arrays, {s.name: s for s in scalars}, frozenset(n for n, _ in arrays))
