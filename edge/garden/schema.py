"""Frozen dataclasses read from and written to JSON documents, with bounds checked.

The garden's data files (plant types, parameter sets) are read on every `polyprune sim`
start; this reader keeps that start-up free of pydantic's import and schema build
(about 0.2 s on the garden Pi class of machine). Supported field types: str, int, float,
bool, Literal[...], tuple[T, T, ...] and tuple[T, ...], dict[str, T], T | None, nested
dataclasses, and `object` (any JSON value).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

from edge.errors import UserError

T = TypeVar("T")
_MISSING = dataclasses.MISSING


def bounded(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
            le: float | None = None, each_ge: float | None = None,
            default: Any = _MISSING) -> Any:
    """A dataclass field whose number (or every number of its tuple, `each_ge`) must lie
    within the bounds."""
    meta = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le),
                              ("each_ge", each_ge)) if v is not None}
    return dataclasses.field(default=default, metadata=meta)


class SchemaError(UserError):
    """A document that does not fit its dataclass; the message names where and what."""


def from_doc(cls: type[T], doc: object, where: str) -> T:
    """An instance of dataclass `cls` from a JSON-like document; SchemaError names the
    first wrong field as `where: a.b.c: what is wrong`."""
    return _read(cls, doc, where, ())


def to_doc(obj: object, *, exclude_none: bool = False) -> Any:
    """A dataclass instance as a JSON-ready document (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if exclude_none and value is None:
                continue
            out[f.name] = to_doc(value, exclude_none=exclude_none)
        return out
    if isinstance(obj, (tuple, list)):
        return [to_doc(v, exclude_none=exclude_none) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_doc(v, exclude_none=exclude_none) for k, v in obj.items()}
    return obj


def _fail(where: str, loc: tuple[str, ...], msg: str) -> typing.NoReturn:
    path = ".".join(loc)
    raise SchemaError(f"{where}: {path}: {msg}" if path else f"{where}: {msg}")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    module = sys.modules[cls.__module__]
    return typing.get_type_hints(cls, vars(module))


def _read(tp: Any, value: object, where: str, loc: tuple[str, ...]) -> Any:
    if dataclasses.is_dataclass(tp):
        return _read_dataclass(tp, value, where, loc)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is object or tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _read(inner, value, where, loc)
    if origin is Literal:
        if value not in args:
            _fail(where, loc, f"must be one of {', '.join(repr(a) for a in args)}, "
                              f"got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            _fail(where, loc, f"must be a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_read(args[0], v, where, (*loc, str(i))) for i, v in enumerate(value))
        if len(value) != len(args):
            _fail(where, loc, f"must hold {len(args)} values, got {len(value)}")
        return tuple(_read(a, v, where, (*loc, str(i)))
                     for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, Mapping):
            _fail(where, loc, f"must be an object, got {type(value).__name__}")
        return {str(k): _read(args[1], v, where, (*loc, str(k))) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            _fail(where, loc, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            _fail(where, loc, f"must be a whole number, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(where, loc, f"must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            _fail(where, loc, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"schema: unsupported field type {tp!r}")


def _read_dataclass(cls: type, value: object, where: str, loc: tuple[str, ...]) -> Any:
    if not isinstance(value, Mapping):
        _fail(where, loc, f"must be an object, got {type(value).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(value) - set(fields))
    if unknown:
        _fail(where, (*loc, unknown[0]), f"unknown field (known: {', '.join(fields)})")
    hints = _hints(cls)
    kwargs = {}
    for name, f in fields.items():
        here = (*loc, name)
        if name not in value:
            if f.default is _MISSING and f.default_factory is _MISSING:
                _fail(where, here, "missing")
            continue
        item = _read(hints[name], value[name], where, here)
        _check_bounds(item, f.metadata, where, here)
        kwargs[name] = item
    return cls(**kwargs)


def _check_bounds(value: Any, meta: Mapping[str, float], where: str,
                  loc: tuple[str, ...]) -> None:
    if not meta:
        return
    if "each_ge" in meta and any(v < meta["each_ge"] for v in value):
        _fail(where, loc, f"every value must be >= {meta['each_ge']}, got {list(value)}")
    tests = (("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
             ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<="))
    for key, ok, sign in tests:
        if key in meta and not ok(value, meta[key]):
            _fail(where, loc, f"must be {sign} {meta[key]}, got {value}")
