"""Field descriptors of the wire messages and the one validator that every path runs.

A message field is either a scalar (int, float, bool, str, `Literal[...]` of str, bytes,
`dict[str, int]`) or a numpy array described by `Arr(dtype, shape, ...)` in its `Annotated`
metadata. Shapes use symbols (`("d",)`, `("n", 3)`): one symbol has one length across all arrays of a
message, which is how the codec checks consistency (an eigenspace basis is d x lambda with the same d
as the mean). Caps on symbols (`DIM_CAPS`) bound sizes. Floats must be finite unless marked
`NonFinite(...)`.

`check_message(cls, values, err)` is the single validator: message construction runs it (raising
`MessageError`) and `schemas.codec.decode` runs it on received fields before `model_construct`
(raising `DecodeError`), so both paths enforce the same rules at a fraction of pydantic's cost.
"""

from __future__ import annotations

import math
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


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_scalar(owner: str, s: ScalarSpec, v: Any, err: type[Exception]) -> Any:
    """Type- and range-check one scalar; returns the value (ints widened to float for float fields)."""
    where = f"{owner}.{s.name}"
    k = s.kind
    if k == "float":
        if isinstance(v, bool) or not isinstance(v, (float, int)):
            raise err(f"{where}: expected a number, got {_short(v)}")
        v = float(v)
        if not math.isfinite(v):
            nf = s.nonfinite
            if nf is None or (math.isnan(v) and not nf.nan) or (math.isinf(v) and not nf.inf):
                raise err(f"{where}: {v} is not allowed (must be finite)")
            return v
    elif k == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise err(f"{where}: expected an integer, got {_short(v)}")
        if not -(2**63) <= v < 2**63:
            raise err(f"{where}: {v} does not fit in int64")
    elif k == "bool":
        if not isinstance(v, bool):
            raise err(f"{where}: expected true/false, got {_short(v)}")
        return v
    elif k in ("str", "lit"):
        if not isinstance(v, str):
            raise err(f"{where}: expected a string, got {_short(v)}")
        if s.choices is not None and v not in s.choices:
            raise err(f"{where}: {v!r} is not one of {sorted(s.choices)}")
        limit = s.max_len or DEFAULT_MAX_STR
        if len(v) > limit:
            raise err(f"{where}: string of {len(v)} characters exceeds the cap of {limit}")
        if s.name_rule is not None and not (v == "" and s.name_rule.allow_empty) and not NAME_RE.match(v):
            raise err(f"{where}: {v!r} is not a valid name (use letters, digits, '_' or '-')")
        return v
    elif k == "bytes":
        if not isinstance(v, bytes):
            raise err(f"{where}: expected bytes, got {type(v).__name__}")
        limit = s.max_len
        if limit is not None and len(v) > limit:
            raise err(f"{where}: {len(v)} bytes exceed the cap of {limit}")
        return v
    elif k == "dict":
        if not isinstance(v, dict):
            raise err(f"{where}: expected an object of name -> integer, got {_short(v)}")
        if len(v) > (s.max_len or 256):
            raise err(f"{where}: {len(v)} entries exceed the cap of {s.max_len or 256}")
        for key, count in v.items():
            if not isinstance(key, str) or len(key) > DEFAULT_MAX_STR:
                raise err(f"{where}: bad key {_short(key)}")
            if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count < 2**63:
                raise err(f"{where}[{key!r}]: expected a non-negative integer, got {_short(count)}")
        return v
    if s.ge is not None and v < s.ge:
        raise err(f"{where}: {v} is below the minimum {s.ge}")
    if s.le is not None and v > s.le:
        raise err(f"{where}: {v} is above the maximum {s.le}")
    return v


def check_arrays(
    owner: str, spec: MessageSpec, caps: dict[str, int], values: dict[str, Any], err: type[Exception]
) -> dict[str, int]:
    """Dtype, shape-consistency, size-cap, finiteness and bound checks; returns the symbol lengths."""
    dims: dict[str, int] = {}
    source: dict[str, str] = {}
    for name, a_spec in spec.arrays:
        where = f"{owner}.{name}"
        a = values.get(name)
        if a is None:
            if a_spec.optional:
                continue
            raise err(f"{where}: required array is missing")
        if not isinstance(a, np.ndarray):
            raise err(f"{where}: expected an array, got {type(a).__name__}")
        if a.dtype != a_spec.np_dtype:
            raise err(f"{where}: dtype {a.dtype.str} is not the required {a_spec.dtype}")
        if a.ndim != len(a_spec.shape):
            raise err(
                f"{where}: shape {a.shape} has {a.ndim} axes, expected {len(a_spec.shape)} "
                f"{tuple(a_spec.shape)}"
            )
        for want, got in zip(a_spec.shape, a.shape, strict=False):
            if isinstance(want, int):
                if got != want:
                    raise err(f"{where}: shape {a.shape} does not match {tuple(a_spec.shape)}")
                continue
            if want in dims:
                if dims[want] != got:
                    raise err(
                        f"{where}: shape {a.shape} gives {want}={got} but {source[want]} has "
                        f"{want}={dims[want]}"
                    )
                continue
            cap = caps.get(want, DEFAULT_MAX_DIM)
            if got > cap:
                raise err(f"{where}: {want}={got} exceeds the cap of {cap}")
            dims[want] = got
            source[want] = name
        if (
            a.size == 0
            or a.dtype.kind not in "fi"
            or (a_spec.nan and a_spec.inf and a_spec.ge is None and a_spec.le is None)
        ):
            continue
        if _bad_values(a, a_spec):
            _explain(where, a, a_spec, err)
    return dims


def _bad_values(a: np.ndarray, spec: Arr) -> bool:
    """Fast screen for NaN / inf / out-of-bound elements (may over-report on float overflow of the
    sum; `_explain` then finds nothing and accepts). Small arrays go through Python floats."""
    ge, le = spec.ge, spec.le
    if a.size <= 16:
        for v in a.ravel().tolist():
            if v != v:
                if not spec.nan:
                    return True
                continue
            if (v == math.inf or v == -math.inf) and not spec.inf:
                return True
            if (ge is not None and v < ge) or (le is not None and v > le):
                return True
        return False
    if a.dtype.kind == "f" and not spec.nan and not spec.inf:
        if not math.isfinite(np.add.reduce(a, axis=None)):  # inf/NaN anywhere makes the sum non-finite
            return True
    elif a.dtype.kind == "f" and not spec.nan:
        lo = a.min()  # NaN propagates through min
        if lo != lo or (ge is not None and lo < ge):
            return True
        ge = None
    if ge is not None and a.min() < ge:
        return True
    return le is not None and a.max() > le


def _explain(where: str, a: np.ndarray, a_spec: Arr, err: type[Exception]) -> None:
    """Slow path of `check_arrays`: count what is wrong and raise with the numbers."""
    if a.dtype.kind == "f":
        n_nan = int(np.count_nonzero(np.isnan(a)))
        n_inf = int(np.count_nonzero(np.isinf(a)))
        if n_nan and not a_spec.nan:
            raise err(f"{where}: {n_nan} NaN values (NaN is never valid here)")
        if n_inf and not a_spec.inf:
            raise err(f"{where}: {n_inf} infinite values (must be finite)")
    if a_spec.ge is not None:
        n_bad = int(np.count_nonzero(a < a_spec.ge))
        if n_bad:
            raise err(f"{where}: {n_bad} values below the minimum {a_spec.ge} (min {float(a.min())!r})")
    if a_spec.le is not None:
        n_bad = int(np.count_nonzero(a > a_spec.le))
        if n_bad:
            raise err(f"{where}: {n_bad} values above the maximum {a_spec.le} (max {float(a.max())!r})")
