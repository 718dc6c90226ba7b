"""The one map from a ``--set`` namespace to its Options class.

A ``--set`` key is ``NAMESPACE.FIELD``: a scenario table (``cost.R``, checked against the
scenario's schema, not here) or an option namespace, whose Options class is found here:

* a controller's name -> its class's ``Options`` (:func:`tracking.controllers.controller_class`);
* a simulator's name -> its class's ``Options`` (:func:`tracking.plants.simulator_class`);
* ``video`` -> :class:`tracking.output.render.VideoOptions`;
* ``safety`` -> :class:`tracking.controllers.safety.SafetyOptions`.

The controller and simulator registries are read when asked, never copied, so a
controller added to ``CONTROLLERS`` at run time (a plugin) has its namespace here at once.
A namespace that belongs to no registry (a plugin's own) is added with :func:`register`.
"""

from __future__ import annotations

import importlib
from typing import Any, Literal

from tracking.controllers import CONTROLLERS, controller_class
from tracking.core.errors import UserError
from tracking.core.options import build_options
from tracking.plants import SIMULATORS, simulator_class

SCENARIO_TABLES = frozenset({"name", "time", "robot", "noise", "reference", "arena", "cost"})

Kind = Literal["controller", "simulator", "safety", "output"]

# Namespaces outside the controller and simulator registries: "module:attr" or a class.
_OTHERS: dict[str, tuple[Kind, str | type]] = {
    "video": ("output", "tracking.output.render:VideoOptions"),
    "safety": ("safety", "tracking.controllers.safety:SafetyOptions"),
}


def register(namespace: str, options: str | type, kind: Kind = "output") -> None:
    """Add ``namespace`` with its Options class (or ``"module:Class"``, imported when
    first asked). A namespace taken by a scenario table or another registry is refused."""
    if namespace in SCENARIO_TABLES or namespace in namespaces():
        raise UserError(f"--set {namespace}: namespace already taken")
    _OTHERS[namespace] = (kind, options)


def namespaces() -> set[str]:
    """Every option namespace ``--set`` accepts (the scenario's tables apart)."""
    return set(CONTROLLERS) | set(SIMULATORS) | set(_OTHERS)


def kind(namespace: str) -> Kind:
    """What a namespace configures: a controller, a simulator, the safety filter or an
    output (``video``)."""
    if namespace in CONTROLLERS:
        return "controller"
    if namespace in SIMULATORS:
        return "simulator"
    if namespace in _OTHERS:
        return _OTHERS[namespace][0]
    raise UserError(f"--set {namespace}: unknown option namespace "
                    f"(one of: {', '.join(sorted(namespaces()))})")


def options_class(namespace: str) -> type:
    """The Options dataclass of ``namespace``; an unknown namespace is a :class:`UserError`."""
    what = kind(namespace)
    if what == "controller":
        return controller_class(namespace).Options
    if what == "simulator":
        return simulator_class(namespace).Options
    target = _OTHERS[namespace][1]
    if isinstance(target, str):
        module, _, attr = target.partition(":")
        target = getattr(importlib.import_module(module), attr)
    return target


def build(namespace: str, values: dict[str, Any] | None) -> Any:
    """``namespace``'s options built from ``--set`` values: every key and value checked,
    a mistake is one :class:`UserError` naming ``namespace.key``."""
    return build_options(options_class(namespace), namespace, values)


__all__ = ["SCENARIO_TABLES", "build", "kind", "namespaces", "options_class", "register"]
