"""The contract checks run on every message: scalars (`check_scalar`) and arrays (`check_arrays`).

Both raise the error class they are given (`MessageError` at construction, `DecodeError` at
decode) with a message naming the field and the value. Arrays are screened with one or two numpy
reductions; only a failing array is examined element-wise to say what is wrong.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from schemas.fields import DEFAULT_MAX_DIM, DEFAULT_MAX_STR, NAME_RE, Arr, MessageSpec, ScalarSpec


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


_ArrayPlan = tuple[tuple[str, Arr, np.dtype, int, tuple[int | str, ...], bool], ...]
_ARRAY_PLANS: dict[int, tuple[MessageSpec, _ArrayPlan]] = {}


def _array_plan(spec: MessageSpec) -> _ArrayPlan:
    """Per array field, once per message class: name, spec, dtype, ndim, shape, and whether its values
    need screening (a float/int array with some NaN/inf/bound rule)."""
    entry = _ARRAY_PLANS.get(id(spec))
    if entry is None or entry[0] is not spec:
        rows = []
        for name, a in spec.arrays:
            free = a.nan and a.inf and a.ge is None and a.le is None
            screen = a.np_dtype.kind in "fi" and not free
            rows.append((name, a, a.np_dtype, len(a.shape), tuple(a.shape), screen))
        entry = _ARRAY_PLANS[id(spec)] = (spec, tuple(rows))
    return entry[1]


def check_arrays(
    owner: str,
    spec: MessageSpec,
    caps: dict[str, int],
    values: dict[str, Any],
    err: type[Exception],
    built: bool = False,
) -> dict[str, int]:
    """Dtype, shape-consistency, size-cap, finiteness and bound checks; returns the symbol lengths.
    `built`: the arrays were made by the codec from their checked descriptors (an ndarray of the
    field's dtype and number of axes each), so those two checks are skipped."""
    dims: dict[str, int] = {}
    source: dict[str, str] = {}
    for name, a_spec, np_dtype, ndim, shape, screen in _array_plan(spec):
        a = values.get(name)
        if a is None:
            if a_spec.optional:
                continue
            raise err(f"{owner}.{name}: required array is missing")
        if not built:
            if not isinstance(a, np.ndarray):
                raise err(f"{owner}.{name}: expected an array, got {type(a).__name__}")
            if a.dtype != np_dtype:
                raise err(f"{owner}.{name}: dtype {a.dtype.str} is not the required {a_spec.dtype}")
        got_shape = a.shape
        if len(got_shape) != ndim:
            raise err(
                f"{owner}.{name}: shape {got_shape} has {len(got_shape)} axes, expected {ndim} {shape}"
            )
        for want, got in zip(shape, got_shape, strict=False):
            if type(want) is int:
                if got != want:
                    raise err(f"{owner}.{name}: shape {got_shape} does not match {shape}")
                continue
            if want in dims:
                if dims[want] != got:
                    raise err(
                        f"{owner}.{name}: shape {got_shape} gives {want}={got} but {source[want]} has "
                        f"{want}={dims[want]}"
                    )
                continue
            cap = caps.get(want, DEFAULT_MAX_DIM)
            if got > cap:
                raise err(f"{owner}.{name}: {want}={got} exceeds the cap of {cap}")
            dims[want] = got
            source[want] = name
        if screen and a.size and _bad_values(a, a_spec):
            _explain(f"{owner}.{name}", a, a_spec, err)
    return dims


def _bad_values(a: np.ndarray, spec: Arr) -> bool:
    """Fast screen for NaN / inf / out-of-bound elements (may over-report on float overflow of the
    sum; `_explain` then finds nothing and accepts). Small arrays go through Python floats."""
    ge, le = spec.ge, spec.le
    if a.size <= 16:
        for v in (a.tolist() if a.ndim == 1 else a.ravel().tolist()):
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
