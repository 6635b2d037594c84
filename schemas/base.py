"""`WireMessage`: the base class of every hiermap wire message (pydantic v2 + numpy arrays).

Each subclass names its schema (`SCHEMA = "hiermap.Frame"`, `VERSION = 1`, so `SCHEMA_ID` is
`"hiermap.Frame/1"`, the string carried in the Zenoh encoding and the MCAP channel metadata), declares
its fields (scalars and `Arr` arrays, see `schemas.fields`), optional size caps (`DIM_CAPS`) and a
`cross_check` for rules between fields. Construction validates with the same rules as decode and
raises `MessageError`; equality is bit-exact on arrays.
"""

from __future__ import annotations

import math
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
