"""``tracking controllers``: the controllers installed, built-in and plugin, with their
``--set`` option keys and defaults."""

from __future__ import annotations

import argparse
from typing import Any

from tracking.controllers import BUILTINS, CONTROLLERS, PLUGINS, REFUSED, controller_class
from tracking.controllers.plugins import option_fields
from tracking.core.errors import UserError
from tracking.core.files import STDOUT, check_outputs, write_json_atomic


def register(sub) -> None:
    p = sub.add_parser(
        "controllers", help="list the controllers installed, with their option keys",
        description="List the built-in controllers and the plugins (entry points of the "
        "group tracking.controllers, TRACKING_CONTROLLERS), each with its --set keys and "
        "their defaults; a plugin that cannot be loaded is listed with the reason. "
        "Writing one: docs/extending.md.")
    p.add_argument("--json", metavar="PATH", help="write the list as JSON ('-': stdout)")
    p.add_argument("--force", action="store_true", help="overwrite --json")
    p.set_defaults(func=cmd_controllers)


def describe(name: str) -> dict[str, Any]:
    """One controller: its name, kind, ``module:Class``, where it was declared, and its
    options (or the error that keeps it from loading)."""
    plugin = PLUGINS.get(name)
    out: dict[str, Any] = {
        "name": name, "kind": "built-in" if name in BUILTINS else "plugin",
        "target": CONTROLLERS[name], "source": plugin.source if plugin else "tracking",
    }
    try:
        cls = controller_class(name)
    except UserError as exc:
        out["error"] = str(exc)
        return out
    out["options"] = [{"key": f"{name}.{key}", "type": kind, "default": _plain(default)}
                      for key, kind, default in option_fields(cls)]
    return out


def _plain(value: Any) -> Any:
    """``value`` as JSON can hold it (a tuple as a list, anything unusual as text)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return str(value)


def text(entries: list[dict[str, Any]], refused: list[dict[str, Any]]) -> str:
    lines = []
    for e in entries:
        lines.append(f"{e['name']}  ({e['kind']}, {e['target']}"
                     + (f", {e['source']}" if e["kind"] == "plugin" else "") + ")")
        if "error" in e:
            lines.append(f"    error: {e['error']}")
        for o in e.get("options", []):
            lines.append(f"    --set {o['key']}={o['default']!r}  ({o['type']})")
        if not e.get("options") and "error" not in e:
            lines.append("    (no options)")
    for r in refused:
        lines.append(f"{r['name']}  (refused: {r['target']}, {r['source']}): {r['reason']}")
    return "\n".join(lines)


def cmd_controllers(args: argparse.Namespace) -> int:
    check_outputs({"--json": args.json}, args.force)
    entries = [describe(name) for name in CONTROLLERS]
    refused = [{"name": p.name, "target": p.target, "source": p.source, "reason": why}
               for p, why in REFUSED]
    if args.json:
        write_json_atomic(args.json, {"controllers": entries, "refused": refused})
    if args.json != STDOUT:
        print(text(entries, refused))
    return 0
