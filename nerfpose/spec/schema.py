"""A small typed loader from YAML data into frozen dataclasses, with field-path errors.

Each dataclass field declares its type (int, float, bool, str, Literal, tuple, list of a
dataclass, a union, Optional, or a free-form dict) and optional bounds in its metadata
(``gt``, ``ge``, ``le``, ``lt``, ``min_len``). Errors name the full field path, e.g.
``capture.spheres.radii[1]: expected a number > 0, got -2.0``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints


class SchemaError(ValueError):
    """Invalid input; ``path`` is the dotted field path and the message says what was expected."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path
        self.reason = message


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} values"
        return "a list"
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp) if a is not type(None))
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if tp is dict or origin is dict:
        return "a mapping"
    return str(tp)


def _check_bounds(value: Any, meta: typing.Mapping, path: str) -> None:
    bounds = [("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
              ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<=")]
    for key, ok, sym in bounds:
        if key in meta and not ok(value, meta[key]):
            raise SchemaError(path, f"expected a number {sym} {meta[key]}, got {value!r}")


def _takes_shape(tp: Any, data: Any) -> bool:
    """Whether a union arm can hold data of this shape (mapping, list, or a scalar)."""
    origin = get_origin(tp)
    mapping = dataclasses.is_dataclass(tp) or tp is dict or origin is dict
    sequence = origin in (list, tuple)
    if tp is Any:
        return True
    if isinstance(data, dict):
        return mapping
    if isinstance(data, (list, tuple)):
        return sequence
    return not (mapping or sequence)


def convert(tp: Any, data: Any, path: str, meta: typing.Mapping | None = None) -> Any:
    """Convert ``data`` to type ``tp`` or raise SchemaError naming ``path``."""
    meta = meta or {}
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if data is None and type(None) in args:
            return None
        errors = []
        arms = [a for a in args if a is not type(None)]
        # Only the arms that take data of this shape, so a mapping's error comes from the mapping arm.
        arms = [a for a in arms if _takes_shape(a, data)] or arms
        for arg in arms:
            try:
                return convert(arg, data, path, meta)
            except SchemaError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise SchemaError(path, f"expected {_describe(tp)}, got {data!r}")
    if tp is bool:
        if not isinstance(data, bool):
            raise SchemaError(path, f"expected true or false, got {data!r}")
        return data
    if tp is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise SchemaError(path, f"expected an integer, got {data!r}")
        _check_bounds(data, meta, path)
        return data
    if tp is float:
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise SchemaError(path, f"expected a number, got {data!r}")
        try:
            value = float(data)
        except OverflowError:  # an integer literal beyond float range
            raise SchemaError(path, f"expected a finite number, got an integer of {len(str(abs(data)))} digits") from None
        if not math.isfinite(value):  # YAML's .inf / .nan: no field has a meaning for them
            raise SchemaError(path, f"expected a finite number, got {value!r}")
        _check_bounds(value, meta, path)
        return value
    if tp is str:
        if not isinstance(data, str) or not data:
            raise SchemaError(path, f"expected a non-empty string, got {data!r}")
        return data
    if origin is Literal:
        if data not in get_args(tp):
            raise SchemaError(path, f"expected {_describe(tp)}, got {data!r}")
        return data
    if origin in (list, tuple):
        if not isinstance(data, (list, tuple)):
            raise SchemaError(path, f"expected {_describe(tp)}, got {data!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(data) != len(args):
                raise SchemaError(path, f"expected {_describe(tp)}, got {len(data)} values")
            items = [convert(a, d, _join(path, i), meta) for i, (a, d) in enumerate(zip(args, data))]
        else:
            item_tp = args[0] if args else Any
            if len(data) < meta.get("min_len", 0):
                raise SchemaError(path, f"expected at least {meta['min_len']} entries, got {len(data)}")
            items = [convert(item_tp, d, _join(path, i), meta) for i, d in enumerate(data)]
        return tuple(items) if origin is tuple else items
    if tp is dict or origin is dict:
        if not isinstance(data, dict):
            raise SchemaError(path, f"expected a mapping, got {data!r}")
        return dict(data)
    if dataclasses.is_dataclass(tp):
        return load_dataclass(tp, data, path)
    if tp is Any:
        return data
    raise TypeError(f"schema: unsupported type {tp!r} at {path}")


def load_dataclass(cls: type, data: Any, path: str = "") -> Any:
    """Build dataclass ``cls`` from a mapping: unknown keys, missing keys and wrong types fail."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SchemaError(path or "(top level)", f"expected a mapping, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise SchemaError(_join(path, str(key)), f"unknown key (expected one of: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        fpath = _join(path, name)
        if name in data:
            kwargs[name] = convert(hints[name], data[name], fpath, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise SchemaError(fpath, f"missing required key (expected {_describe(hints[name])})")
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if callable(check):
        check(path)
    return obj
