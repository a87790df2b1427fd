"""Case files for tests: a shipped case with keys changed, written back as TOML."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

CASES = Path(__file__).resolve().parents[2] / "cases"
DELETE = object()
"""Value for :func:`mutate` that removes the key."""


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dump_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested dictionaries of scalars and lists (sub-tables as [a.b])."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + "\n"
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            text += f"\n[{name}]\n" + dump_toml(v, name)
    return text


def mutate(base: str, changes: dict) -> dict:
    """The shipped case ``base`` with ``{"dotted.key": value or DELETE}`` applied."""
    data = tomllib.loads((CASES / base).read_text())
    for path, value in changes.items():
        *head, last = path.split(".")
        table = data
        for k in head:
            table = table.setdefault(k, {})
        if value is DELETE:
            table.pop(last, None)
        else:
            table[last] = value
    return data
