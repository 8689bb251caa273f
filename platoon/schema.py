"""Strict loading of TOML tables into frozen dataclasses.

Every field of a dataclass is a key of its table; an unknown or misspelt key, a value of the
wrong type or out of range is an :class:`~platoon.errors.InputError` that names the file, the
dotted field, the value and what is allowed.  Nothing is ever silently ignored.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, Union

from platoon.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is an :class:`InputError`."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError("file not found", file=str(path)) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a TOML file", file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", file=str(path)) from None
    except UnicodeDecodeError as exc:
        raise InputError(f"is not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset "
                         f"{exc.start}); TOML files must be UTF-8: save it as UTF-8",
                         file=str(path)) from None
    except PermissionError:
        raise InputError("cannot be read (permission denied)", file=str(path)) from None


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        (inner, *_) = typing.get_args(tp)
        return f"a list of {_type_name(inner)}"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is dict:
        return f"a table of {_type_name(typing.get_args(tp)[1])}"
    if tp is type(None):
        return "absent"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints(cls)``, evaluated once per class (it was two thirds of the
    time of loading an experiment: a sweep or a map loads hundreds)."""
    return typing.get_type_hints(cls)


class Loader:
    """Converts nested TOML values into dataclasses, naming ``file`` in every error."""

    def __init__(self, file: str):
        self.file = file

    def error(self, field: str, message: str) -> InputError:
        return InputError(message, file=self.file, field=field)

    def load(self, cls: type, data: Any, field: str) -> Any:
        if not isinstance(data, dict):
            raise self.error(field, f"expected a table, got {data!r}")
        hints = _type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        unknown = [k for k in data if k not in fields]
        if unknown:
            key = unknown[0]
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.error(
                _join(field, key),
                f"unknown key{hint}; allowed keys: {', '.join(sorted(fields))}",
            )
        kwargs = {}
        for name, f in fields.items():
            sub = _join(field, name)
            if name in data:
                kwargs[name] = self.convert(hints[name], data[name], sub)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise self.error(sub, "missing required key")
        try:
            return cls(**kwargs)
        except InputError as exc:
            if exc.file is None:
                raise InputError(str(exc), file=self.file) from None
            raise

    def convert(self, tp: Any, value: Any, field: str) -> Any:
        origin = typing.get_origin(tp)
        if origin in (Union, types.UnionType):
            args = typing.get_args(tp)
            real = [a for a in args if a is not type(None)]
            if len(real) == 1 and (dataclasses.is_dataclass(real[0])
                                   or typing.get_origin(real[0]) is dict
                                   or (typing.get_origin(real[0]) is tuple
                                       and dataclasses.is_dataclass(typing.get_args(real[0])[0]))):
                # an optional table, a table of tables or an array of tables: its own errors
                return self.convert(real[0], value, field)
            errors = []
            for arg in args:
                if arg is type(None):
                    continue
                try:
                    return self.convert(arg, value, field)
                except InputError as exc:
                    errors.append(exc)
            if isinstance(value, float) and not math.isfinite(value):
                raise self.error(field, f"expected a finite number, got {value!r}")
            raise self.error(field, f"expected {_type_name(tp)}, got {value!r}")
        if origin is typing.Literal:
            allowed = typing.get_args(tp)
            if value not in allowed:
                raise self.error(
                    field, f"{value!r} is not allowed; allowed: {', '.join(map(repr, allowed))}"
                )
            return value
        if origin is tuple:
            inner = typing.get_args(tp)[0]
            if not isinstance(value, list):
                raise self.error(field, f"expected {_type_name(tp)}, got {value!r}")
            return tuple(self.convert(inner, v, f"{field}[{i}]") for i, v in enumerate(value))
        if origin is dict:
            key_tp, value_tp = typing.get_args(tp)
            if not isinstance(value, dict):
                raise self.error(field, f"expected {_type_name(tp)}, got {value!r}")
            return {self.convert(key_tp, k, field): self.convert(value_tp, v, _join(field, k))
                    for k, v in value.items()}
        if dataclasses.is_dataclass(tp):
            return self.load(tp, value, field)
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(field, f"expected a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise self.error(field, f"expected a finite number, got {value!r}")
            return value
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(field, f"expected an integer, got {value!r}")
            return value
        if tp is bool:
            if not isinstance(value, bool):
                raise self.error(field, f"expected true or false, got {value!r}")
            return value
        if tp is str:
            if not isinstance(value, str):
                raise self.error(field, f"expected a string, got {value!r}")
            return value
        if tp is Any:
            return value
        raise TypeError(f"unsupported schema type {tp!r} at {field}")  # pragma: no cover


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def to_toml_dict(obj: Any) -> Any:
    """A dataclass tree as plain TOML-writable values (``None`` fields are left out)."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v is None:
                continue
            out[f.name] = to_toml_dict(v)
        return out
    if isinstance(obj, tuple):
        return [to_toml_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_toml_dict(v) for k, v in obj.items() if v is not None}
    return obj
