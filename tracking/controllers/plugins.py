"""Controllers from outside the package: how a plugin is found, loaded and checked.

A plugin is a subclass of :class:`tracking.controllers.base.Controller` (a subclass, not
any object with an ``act``: it then has the loop's ``reset``/``applied``/``u_prev``, the
``Options``, ``plan``, ``info`` and ``counters`` every tool reads). It is named

* by an entry point of the group ``tracking.controllers`` in an installed package
  (``[project.entry-points."tracking.controllers"] mine = "pkg.mod:Mine"``): ``mine``;
* by an importable path ``module:Class``; its ``--set`` namespace (and the name a result
  file and a sweep row give it) is then the class's ``name`` attribute;
* by the environment variable ``TRACKING_CONTROLLERS``: ``name=module:Class`` pairs,
  comma-separated. A ``module:Class`` given on the command line is added to it, so the
  worker processes of a sweep know the name too.

Every mistake is one :class:`PluginError` line naming the plugin and the reason; a
control that is not 2 finite numbers in the scenario's box is a :class:`ControlError`.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import inspect
import os
import re
from dataclasses import dataclass
from typing import Any

from tracking.controllers.base import ControlError, Controller, check_control
from tracking.core.errors import UserError

GROUP = "tracking.controllers"  # the entry-point group
ENV = "TRACKING_CONTROLLERS"  # name=module:Class pairs, comma-separated
NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")  # a name that can be a --set namespace
# Names a controller cannot take: the scenario's tables and the other --set namespaces
# (tracking.experiments.registry; tests/test_plugins.py keeps the two in step).
RESERVED = frozenset({"name", "time", "robot", "noise", "reference", "arena", "cost",
                      "safety", "video"})


class PluginError(UserError):
    """A controller plugin that cannot be used: the plugin and the reason, in one line."""

    def __init__(self, plugin: str, reason: str, target: str | None = None):
        self.plugin, self.reason = plugin, reason
        also = f" ({target})" if target and target != plugin else ""
        super().__init__(f"controller plugin {plugin}{also}: {reason}")


@dataclass(frozen=True)
class Plugin:
    """A controller found outside the built-ins: its name, ``module:Class`` and where it
    was declared (``entry point of DIST VERSION``, ``TRACKING_CONTROLLERS``, ``path``)."""

    name: str
    target: str
    source: str


def discover() -> tuple[list[Plugin], list[tuple[Plugin, str]]]:
    """The plugins declared by entry points and ``TRACKING_CONTROLLERS`` (nothing is
    imported), and those refused with the reason (a bad name, a name given twice)."""
    found: list[Plugin] = []
    for ep in importlib.metadata.entry_points(group=GROUP):
        dist = getattr(ep, "dist", None)
        where = f"entry point of {dist.name} {dist.version}" if dist else "entry point"
        found.append(Plugin(ep.name, ep.value, where))
    for item in filter(None, (s.strip() for s in os.environ.get(ENV, "").split(","))):
        name, _, target = item.partition("=")
        found.append(Plugin(name.strip(), target.strip(), ENV))
    kept: dict[str, Plugin] = {}
    refused: list[tuple[Plugin, str]] = []
    for plugin in found:
        reason = name_problem(plugin.name) or target_problem(plugin.target)
        other = kept.get(plugin.name)
        if reason is None and other is not None and other.target != plugin.target:
            reason = f"the name is taken by {other.target} ({other.source})"
        if reason is not None:
            refused.append((plugin, reason))
        elif other is None:
            kept[plugin.name] = plugin
    return list(kept.values()), refused


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a controller, or None."""
    if not NAME.match(name):
        return (f"name {name!r} is not a --set namespace (letters, digits, '_' and '-', "
                "not starting with a digit)")
    if name in RESERVED:
        return f"name {name!r} is taken by the scenario or another --set namespace"
    return None


def target_problem(target: str) -> str | None:
    """Why ``target`` is not a ``module:Class`` path, or None."""
    module, sep, attr = target.partition(":")
    if not sep or not module.strip() or not attr.strip():
        return f"{target!r} is not module:Class"
    return None


def load(target: str, plugin: str) -> type[Controller]:
    """Import ``target`` (``module:Class``) and check it is a controller class; every
    failure is a :class:`PluginError` naming ``plugin``."""
    problem = target_problem(target)
    if problem:
        raise PluginError(plugin, problem)
    module, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module)
    except Exception as exc:  # a plugin's import may fail in any way: say which
        raise PluginError(plugin, f"cannot import module {module!r}: "
                          f"{type(exc).__name__}: {exc}", target) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(plugin, f"module {module!r} has no {attr!r}", target)
        obj = getattr(obj, part)
    problem = class_problem(obj)
    if problem:
        raise PluginError(plugin, problem, target)
    return obj


def class_problem(cls: Any) -> str | None:
    """Why ``cls`` is not a concrete Controller subclass with a usable ``name`` and
    ``Options``, or None."""
    if not inspect.isclass(cls):
        return "not a class"
    if not issubclass(cls, Controller):
        has_act = callable(getattr(cls, "act", None))
        return ("has an act() but " if has_act else "has no act(k, state) and ") + \
            "is not a subclass of tracking.controllers.Controller"
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        return "does not define " + ", ".join(f"{m}(k, state)" if m == "act" else m
                                              for m in missing)
    name = getattr(cls, "name", None)
    if not isinstance(name, str):
        return "has no class attribute name (a str)"
    problem = name_problem(name)
    if problem:
        return f"its {problem}"
    if not (inspect.isclass(cls.Options) and dataclasses.is_dataclass(cls.Options)):
        return "its Options is not a dataclass"
    return None


def option_fields(cls: type[Controller]) -> list[tuple[str, str, Any]]:
    """The ``--set`` keys of ``cls``: (name, type, default) of each Options field."""
    out = []
    for f in dataclasses.fields(cls.Options):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = "(required)"
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        out.append((f.name, kind, default))
    return out


__all__ = ["ENV", "GROUP", "RESERVED", "ControlError", "Plugin", "PluginError",
           "check_control", "class_problem", "discover", "load", "option_fields"]
