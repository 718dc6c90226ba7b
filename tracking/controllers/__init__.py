"""Controllers, by name. Each kind is one module; the registry imports it when asked."""

from __future__ import annotations

import importlib
from typing import Any

from tracking.controllers.base import Controller
from tracking.core.errors import UserError
from tracking.core.options import build_options

CONTROLLERS: dict[str, str] = {
    "baseline": "tracking.controllers.baseline:BaselineController",
    "cec": "tracking.controllers.cec.controller:CecController",
    "gpi": "tracking.controllers.gpi.controller:GPIController",
}


def controller_class(name: str) -> type[Controller]:
    if name not in CONTROLLERS:
        raise UserError(
            f"--controller: unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})"
        )
    module, _, attr = CONTROLLERS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def make_controller(name: str, options: dict[str, Any] | None = None,
                    safety: dict[str, Any] | None = None) -> Controller:
    """Build controller ``name``; ``options`` are its ``--set name.KEY`` values, ``safety``
    the ``--set safety.KEY`` ones (``safety.filter = true`` wraps it in the safety filter,
    :mod:`tracking.controllers.safety`)."""
    from tracking.controllers.safety import wrap_safety

    cls = controller_class(name)
    return wrap_safety(cls(build_options(cls.Options, name, options)), safety)


__all__ = ["CONTROLLERS", "Controller", "controller_class", "make_controller"]
