"""Controllers, by name. Each kind is one module; the registry imports it when asked.

``CONTROLLERS`` maps a name to ``module:Class``: the built-ins, then the plugins declared
by entry points of the group ``tracking.controllers`` and by ``TRACKING_CONTROLLERS``
(:mod:`tracking.controllers.plugins`; a built-in's name cannot be taken). A
``module:Class`` path is a controller too: :func:`controller_class` imports it, checks it
and adds it under its class's ``name``, which is then its ``--set`` namespace.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

from tracking.controllers import plugins
from tracking.controllers.base import Controller
from tracking.controllers.plugins import ControlError, Plugin, PluginError
from tracking.core.errors import UserError
from tracking.core.options import build_options
from tracking.plants import SIMULATORS

BUILTINS: dict[str, str] = {
    "baseline": "tracking.controllers.baseline:BaselineController",
    "cec": "tracking.controllers.cec.controller:CecController",
    "gpi": "tracking.controllers.gpi.controller:GPIController",
}

CONTROLLERS: dict[str, str] = dict(BUILTINS)
PLUGINS: dict[str, Plugin] = {}  # the plugins in CONTROLLERS, by name
REFUSED: list[tuple[Plugin, str]] = []  # plugins declared but not usable, and why


def _add(plugin: Plugin) -> str | None:
    """Put ``plugin`` in the registry; the reason when its name is taken."""
    if plugin.name in SIMULATORS:
        return f"name {plugin.name!r} is taken by a simulator"
    taken = CONTROLLERS.get(plugin.name)
    if taken is not None and taken != plugin.target:
        where = "a built-in" if plugin.name in BUILTINS else PLUGINS[plugin.name].source
        return f"name {plugin.name!r} is taken by {taken} ({where})"
    if plugin.name not in BUILTINS:
        CONTROLLERS[plugin.name] = plugin.target
        PLUGINS.setdefault(plugin.name, plugin)
    return None


def _discover() -> None:
    found, refused = plugins.discover()
    REFUSED.extend(refused)
    for plugin in found:
        reason = _add(plugin)
        if reason is not None:
            REFUSED.append((plugin, reason))


_discover()


def controller_class(name: str) -> type[Controller]:
    """The class of controller ``name``: a built-in, a plugin or a ``module:Class`` path
    (then added under its class's ``name``). A mistake is one :class:`UserError` line."""
    if name in BUILTINS:
        module, _, attr = BUILTINS[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    if name in CONTROLLERS:
        cls = plugins.load(CONTROLLERS[name], name)
        if cls.name != name:
            raise PluginError(name, f"its class is named {cls.name!r}: give the plugin the "
                              "name of its class", CONTROLLERS[name])
        return cls
    if ":" in name:
        cls = plugins.load(name, name)
        reason = _add(Plugin(cls.name, name, "path"))
        if reason is not None:
            raise PluginError(name, reason)
        _export(cls.name, name)
        return cls
    installed = f"installed: {', '.join(CONTROLLERS)}; or give module:Class"
    why = next((why for p, why in REFUSED if p.name == name), None)
    if why is not None:
        raise UserError(f"--controller: plugin {name!r} refused: {why} ({installed})")
    raise UserError(f"--controller: unknown controller {name!r} ({installed})")


def _export(name: str, target: str) -> None:
    """Add ``name=target`` to ``TRACKING_CONTROLLERS``, for worker processes."""
    items = [s for s in os.environ.get(plugins.ENV, "").split(",") if s.strip()]
    pair = f"{name}={target}"
    if pair not in items:
        os.environ[plugins.ENV] = ",".join([*items, pair])


def controller_name(name: str) -> str:
    """The registered name of controller ``name`` (for ``module:Class``, its class's
    ``name``): its ``--set`` namespace, and its label in results and sweeps."""
    return name if name in CONTROLLERS else controller_class(name).name


def parse_controllers(text: str, flag: str = "--controllers") -> tuple[str, ...]:
    """A comma list of controllers (names or ``module:Class``) as registered names, each
    checked (imported) and given once; a mistake is one :class:`UserError` naming ``flag``."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UserError(f"{flag}: give at least one name")
    out: list[str] = []
    for n in names:
        try:
            controller_class(n)
            name = controller_name(n)
        except PluginError:
            raise
        except UserError as exc:
            raise UserError(f"{flag} {n}: {str(exc).removeprefix('--controller: ')}") \
                from None
        if name in out:
            raise UserError(f"{flag} {text}: {name!r} is given twice")
        out.append(name)
    return tuple(out)


def make_controller(name: str, options: dict[str, Any] | None = None,
                    safety: dict[str, Any] | None = None) -> Controller:
    """Build controller ``name`` (a registered name or ``module:Class``); ``options`` are
    its ``--set NAME.KEY`` values, ``safety`` the ``--set safety.KEY`` ones
    (``safety.filter = true`` wraps it in the safety filter,
    :mod:`tracking.controllers.safety`)."""
    from tracking.controllers.safety import wrap_safety

    cls = controller_class(name)
    return wrap_safety(cls(build_options(cls.Options, controller_name(name), options)), safety)


__all__ = ["BUILTINS", "CONTROLLERS", "PLUGINS", "REFUSED", "ControlError", "Controller",
           "PluginError", "controller_class", "controller_name", "make_controller",
           "parse_controllers"]
