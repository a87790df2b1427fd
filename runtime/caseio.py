"""Case files: TOML into frozen, validated dataclasses.

A case file is a TOML document. :func:`build` turns the parsed dictionary into a
tree of frozen dataclasses, refusing unknown keys, missing required keys and
values of the wrong type with a :class:`~runtime.errors.CaseError` that names
the key by its dotted path (``flow.tau``). Range checks live in each class's
``__post_init__`` and use :func:`require` so their errors name the key too.

Supported field types: ``int`` (a float is accepted only when it is an exact
integer, ``2.0``; ``2.5`` is refused, never truncated), ``float`` (an int is
accepted; ``nan`` and ``inf`` are refused), ``bool``,
``str``, :class:`enum.Enum` subclasses (given by value), ``tuple[T, ...]`` and
``tuple[T1, T2]``, ``Optional[T]`` / ``T | None`` and nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from runtime.errors import CaseError

__all__ = ["load_toml", "build", "require", "as_dict", "load_case", "convert", "take"]


def load_toml(path) -> dict:
    """Read a TOML case file.

    Raises
    ------
    CaseError
        If the file does not exist or is not valid TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise CaseError(f"case file not found: {path}")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: not valid TOML: {exc}") from None


def require(condition: bool, key: str, message: str) -> None:
    """Raise ``CaseError("key: message")`` unless ``condition`` holds."""
    if not condition:
        raise CaseError(f"{key}: {message}")


def convert(value: Any, tp, key: str):
    """Check ``value`` against the type annotation ``tp`` and convert it (see the module
    docstring); a wrong type raises ``CaseError("key: expected ...")``."""
    return _convert(value, tp, key)


def take(table: dict, name: str, tp, default, where: str):
    """Remove ``name`` from the raw ``table`` and return it checked against ``tp``.

    For the few keys an adapter reads itself before building its dataclass; ``default``
    (returned as is) when absent. A wrong type names ``where.name``.
    """
    if name not in table:
        return default
    return _convert(table.pop(name), tp, _join(where, name))


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp, key: str):
    """Check and convert one value against a type annotation."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except CaseError as exc:
                errors.append(str(exc))
        raise CaseError(errors[0] if len(errors) == 1 else
                        f"{key}: {value!r} does not match {_type_name(tp)}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise CaseError(f"{key}: expected a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise CaseError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise CaseError(f"{key}: expected a table [{key}], got {type(value).__name__}")
        return build(tp, value, key)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        allowed = [m.value for m in tp]
        for member in tp:
            if member.value == value:
                return member
        raise CaseError(f"{key}: {value!r} is not one of {allowed}")
    if tp is bool:
        if not isinstance(value, bool):
            raise CaseError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise CaseError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CaseError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise CaseError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise CaseError(f"{key}: expected a string, got {value!r}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"caseio cannot convert to {tp!r} (field {key})")


def build(cls, data: dict, where: str):
    """Build the frozen dataclass ``cls`` from a parsed TOML table.

    Parameters
    ----------
    cls : type
        A dataclass; nested dataclass fields are built recursively.
    data : dict
        The table (``None`` is taken as an empty table).
    where : str
        Dotted path of the table, used in error messages (``"flow"``).

    Raises
    ------
    CaseError
        Unknown key, missing required key, wrong type, or a failed range check
        of the class's ``__post_init__``; the message starts with the key path.
    """
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise CaseError(f"{where}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise CaseError(f"{_join(where, unknown[0])}: unknown key "
                        f"(allowed in [{where}]: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        key = _join(where, name)
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise CaseError(f"{key}: missing required key")
    try:
        return cls(**kwargs)
    except CaseError as exc:
        msg = str(exc)
        # __post_init__ checks name the key relative to the table; make it absolute.
        if where and not msg.startswith(where + "."):
            msg = _join(where, msg)
        raise CaseError(msg) from None


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def as_dict(obj) -> Any:
    """A JSON-able plain form of a case object (dataclasses, enums, tuples)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, (list, tuple)):
        return [as_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): as_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def load_case(path, cls, where: str = ""):
    """Read a TOML file and build ``cls`` from it (see :func:`build`)."""
    return build(cls, load_toml(path), where)


def dumps(obj) -> str:
    """The resolved case as indented JSON."""
    return json.dumps(as_dict(obj), indent=2, sort_keys=False)
