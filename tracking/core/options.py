"""Options of controllers, simulators and renderers: frozen dataclasses filled from
``--set NAMESPACE.KEY=VALUE``. A class validates its own values in ``__post_init__`` by
raising :class:`OptionError`; this module checks names and types."""

from __future__ import annotations

import math
import types
import typing
from dataclasses import fields, is_dataclass
from typing import Any, TypeVar

from tracking.core.errors import OptionError

T = TypeVar("T")


def _coerce(value: Any, typ: Any, key: str) -> Any:
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(typ)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except OptionError:
                pass
        raise OptionError(key, f"must be {typ}, got {value!r}")
    if origin is typing.Literal:
        allowed = typing.get_args(typ)
        if value not in allowed:
            raise OptionError(key, f"must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(typ)
        if not isinstance(value, list | tuple):
            raise OptionError(key, f"must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key) for v in value)
        if len(value) != len(args):
            raise OptionError(key, f"must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
    if typ is bool:
        if not isinstance(value, bool):
            raise OptionError(key, f"must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise OptionError(key, f"must be an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise OptionError(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise OptionError(key, f"must be a finite number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, str):
            raise OptionError(key, f"must be a string, got {value!r}")
        return value
    return value


def build_options(cls: type[T], namespace: str, values: dict[str, Any] | None = None) -> T:
    """An instance of the options dataclass ``cls`` with ``values`` (keys without the
    namespace) applied; unknown keys and wrong types raise OptionError naming
    ``namespace.key``."""
    assert is_dataclass(cls)
    values = values or {}
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls) if f.init}
    kwargs = {}
    for key, value in values.items():
        dotted = f"{namespace}.{key}"
        if key not in known:
            raise OptionError(dotted, f"unknown option (allowed: {', '.join(sorted(known))})")
        kwargs[key] = _coerce(value, hints[key], dotted)
    try:
        return cls(**kwargs)
    except OptionError as exc:
        if not exc.key.startswith(namespace + "."):
            raise OptionError(f"{namespace}.{exc.key}", exc.reason) from None
        raise
