"""Participant registry: registry names -> factories.

A factory is called as ``factory(section, case)`` (``section``: the raw TOML table
of the role, ``case``: the :class:`coupler.config.CoupledCase`) and returns a
:class:`coupler.participant.Participant`.  ``[coupling.solvers]`` picks the name
for each role, so a solver is swapped for another that reads and writes the same
fields by registering it and naming it there.  Entries are ``"module:attribute"``
strings, imported only when used, so importing the registry loads no solver.
"""

from __future__ import annotations

import importlib
from typing import Callable

from runtime.errors import CaseError

__all__ = ["REGISTRY", "register", "resolve", "create", "names"]

REGISTRY: dict[str, str | Callable] = {
    "flow": "flow_lbm.participant:FlowParticipant",
    "membrane": "membrane_fem.participant:MembraneParticipant",
    "transport": "transport_lbm.participant:TransportParticipant",
    "toy_flow": "coupler.toy:ToyFlow",
    "toy_membrane": "coupler.toy:ToyMembrane",
    "toy_transport": "coupler.toy:ToyTransport",
}


def register(name: str, factory: str | Callable, *, replace: bool = False) -> None:
    """Add ``name`` -> ``factory`` (a callable or a ``"module:attribute"`` string).

    Raises
    ------
    ValueError
        If ``name`` is taken and ``replace`` is false.
    """
    if name in REGISTRY and not replace:
        raise ValueError(f"participant {name!r} is already registered ({REGISTRY[name]!r})")
    REGISTRY[name] = factory


def names() -> tuple:
    """Registered names."""
    return tuple(REGISTRY)


def resolve(name: str, key: str = "coupling.solvers") -> Callable:
    """The factory registered as ``name``.

    Raises
    ------
    CaseError
        Naming ``key`` if ``name`` is unknown or its module cannot be imported.
    """
    entry = REGISTRY.get(name)
    if entry is None:
        raise CaseError(f"{key}: {name!r} is not a registered participant "
                        f"(registered: {', '.join(REGISTRY)})")
    if callable(entry):
        return entry
    module, _, attr = entry.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise CaseError(f"{key}: participant {name!r} -> {entry} cannot be loaded: {exc}") from exc


def create(role: str, case) -> object:
    """Build the participant filling ``role`` in ``case``.

    Raises
    ------
    CaseError
        If the factory's participant fills another role.
    """
    name = case.solver(role)
    key = f"coupling.solvers.{role}"
    participant = resolve(name, key)(case.sections[role], case)
    if getattr(participant, "role", None) != role:
        raise CaseError(f"{key}: {name!r} fills role {getattr(participant, 'role', None)!r}, "
                        f"not {role!r}")
    return participant
