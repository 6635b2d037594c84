"""`WireMessage`: the base class of every hiermap wire message (pydantic v2 + numpy arrays).

Each subclass names its schema (`SCHEMA = "hiermap.Frame"`, `VERSION = 1`, so `SCHEMA_ID` is
`"hiermap.Frame/1"`, the string carried in the Zenoh encoding and the MCAP channel metadata), declares
its fields (scalars and `Arr` arrays, see `schemas.fields`), optional size caps (`DIM_CAPS`) and a
`cross_check` for rules between fields. Construction validates with the same rules as decode and
raises `MessageError`; equality is bit-exact on arrays.

`trusted()`: inside this context (per thread) construction only converts types (numpy scalars to
Python ones, arrays to their dtype, C order) and skips the contract checks. It is for a service's
own outputs built from the core's values, which its consumers validate anyway when they decode
them (the receiving boundary always checks): the same message and the same codec bytes, 3-5x
cheaper (tests/test_schemas.py). A value the core got wrong then shows as a `decode` rejection
downstream instead of a `MessageError` here.
"""

from __future__ import annotations

import math
import operator
import threading
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from schemas.checks import check_arrays, check_scalar
from schemas.errors import MessageError
from schemas.fields import MessageSpec, build_spec


class WireMessage(BaseModel):
    """Base of all messages. Subclasses set SCHEMA, VERSION and (optionally) DIM_CAPS."""

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True, extra="forbid")

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 0
    SCHEMA_ID: ClassVar[str] = ""
    DIM_CAPS: ClassVar[dict[str, int]] = {}
    _spec: ClassVar[MessageSpec]

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        if cls.SCHEMA:
            cls.SCHEMA_ID = f"{cls.SCHEMA}/{cls.VERSION}"
            cls._spec = build_spec(cls.model_fields)

    def __init__(self, **data: Any) -> None:
        if _trust.on:
            _trusted_init(self, data)
            return
        try:
            super().__init__(**data)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            raise MessageError(
                f"{type(self).__name__}.{loc}: {first['msg']} (got {first.get('input')!r:.60})"
            ) from None

    @model_validator(mode="after")
    def _check_contract(self) -> WireMessage:
        validate_values(type(self), self.__dict__, MessageError)
        return self

    @classmethod
    def cross_check(cls, values: dict[str, Any], dims: dict[str, int], err: type[Exception]) -> None:
        """Rules between fields beyond shared shape symbols (override in subclasses)."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(v, other.__dict__[k]) for k, v in self.__dict__.items())

    __hash__ = None  # type: ignore[assignment]  # arrays are not hashable


class _Trust(threading.local):
    on = False


_trust = _Trust()


class trusted:  # noqa: N801 - used like a function: `with trusted(): msg = Label.from_core(...)`
    """Context manager: messages constructed in this thread skip the contract checks (see the module
    docstring). Nests; not for values from outside the process."""

    def __enter__(self) -> None:
        self._was = _trust.on
        _trust.on = True

    def __exit__(self, *exc: object) -> None:
        _trust.on = self._was


_setattr = object.__setattr__
_REQUIRED = object()
_INT, _FLOAT, _BOOL, _STR, _ARRAY, _OTHER = range(6)
_KINDS = {"int": _INT, "float": _FLOAT, "bool": _BOOL, "str": _STR, "lit": _STR}
_Plan = tuple[tuple[str, int, Any, Any], ...]
_TRUSTED_PLANS: dict[type, _Plan] = {}


def _trusted_plan(cls: type[WireMessage]) -> _Plan:
    """Per field: name, kind, array converter (`Arr.coerce`) and default maker (`_REQUIRED` if none)."""
    plan = _TRUSTED_PLANS.get(cls)
    if plan is None:
        arrays = dict(cls._spec.arrays)
        kinds = {s.name: _KINDS.get(s.kind, _OTHER) for s in cls._spec.scalars}
        rows = []
        for name, fi in cls.model_fields.items():
            if fi.is_required():
                default: Any = _REQUIRED
            elif fi.default_factory is not None:
                default = fi.default_factory  # a fresh value per message, as pydantic does
            else:
                default = lambda d=fi.default: d  # noqa: E731
            if name in arrays:
                rows.append((name, _ARRAY, arrays[name].coerce, default))
            else:
                rows.append((name, kinds[name], None, default))
        plan = _TRUSTED_PLANS[cls] = tuple(rows)
    return plan


def _trusted_init(self: WireMessage, data: dict[str, Any]) -> None:
    """Fill a message from trusted values: Python scalar types, arrays in their dtype, no checks."""
    cls = type(self)
    values: dict[str, Any] = {}
    given = 0
    name = ""
    try:
        for name, kind, coerce, default in _trusted_plan(cls):
            if name in data:
                v = data[name]
                given += 1
                t = type(v)
                if kind == _FLOAT:
                    if t is not float:
                        v = float(v)
                elif kind == _INT:
                    if t is not int:
                        v = operator.index(v)  # numpy integers; a float is an error, as validated
                elif kind == _STR:
                    if t is not str:
                        raise TypeError(f"expected a string, got {t.__name__}")
                elif kind == _BOOL:
                    if t is not bool:
                        if not isinstance(v, np.bool_):
                            raise TypeError(f"expected true/false, got {t.__name__}")
                        v = bool(v)
                elif kind == _ARRAY:
                    v = coerce(v)
                values[name] = v
            elif default is _REQUIRED:
                raise MessageError(f"{cls.__name__}.{name}: Field required")
            else:
                values[name] = default()
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{cls.__name__}.{name}: {exc}") from None
    if given != len(data):
        extra = next(k for k in data if k not in values)
        raise MessageError(f"{cls.__name__}.{extra}: Extra inputs are not permitted")
    _setattr(self, "__dict__", values)
    _setattr(self, "__pydantic_fields_set__", set(data))
    _setattr(self, "__pydantic_extra__", None)
    _setattr(self, "__pydantic_private__", None)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and a.tobytes() == b.tobytes()
        )
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def validate_values(cls: type[WireMessage], values: dict[str, Any], err: type[Exception]) -> None:
    """Run every contract rule of `cls` over a field dict (scalars already present)."""
    owner = cls.__name__
    for s in cls._spec.scalars:
        check_scalar(owner, s, values[s.name], err)
    dims = check_arrays(owner, cls._spec, cls.DIM_CAPS, values, err)
    cls.cross_check(values, dims, err)
