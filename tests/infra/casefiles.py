"""Case files for tests: a shipped case with keys changed, written back as TOML."""

from __future__ import annotations

import tomllib
from pathlib import Path

from coupler.sweep import dump_toml  # noqa: F401  (the tests write their cases with it)

CASES = Path(__file__).resolve().parents[2] / "cases"
DELETE = object()
"""Value for :func:`mutate` that removes the key."""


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
