"""Generated and compiled C for CEC's NLP functions, cached on disk (``cec.codegen``).

A solver built on the symbolic NLP evaluates its functions (the constraints, their
Jacobian, the Hessian of the Lagrangian) in CasADi's virtual machine. Here CasADi writes
those functions as C (``generate_dependencies``), a C compiler builds a shared library
(:mod:`tracking.core.codegen`: ``FLAGS``, and ``NATIVE`` for this CPU where the compiler
reports what that means), and the solver is built on the library instead (``nlpsol(name, plugin,
"nlp.so", options)``): the same operations in the same order, so the same iterates (equal
to the last bit on recorded MuJoCo states, measured), at about 1.5× the speed of the
identified model's IPOPT solve (the Hessian of its RK4 steps dominates).

The library is cached under ``$XDG_CACHE_HOME/tracking/cec/`` (``~/.cache/tracking/cec/``;
``TRACKING_CEC_CACHE`` names another directory), one file per key: a hash of the NLP's
expression (its serialized cost and constraints, which hold the options that shape the
problem, the number of obstacle slots and the model's parameters; the scenario's own
numbers, dt, costs, walls and pads, are parameters of the NLP, so scenarios of one shape
share a library: the 61 committed scenarios need 6 on MuJoCo), the solver plugin and
Hessian that decide which derivative functions are generated, the compiler, its flags,
the CPU target they resolve to and the CasADi version. A fresh process with the same
problem loads the file and compiles nothing; any change to the model or the problem's
shape is a new key, so a new file.

The compiler is ``$TRACKING_CC`` if set, else ``gcc``, else ``cc``. When none is found
(or it fails), CEC uses the interpreted functions and says so once per process, on the
logger ``tracking`` (WARNING). ``TRACKING_CEC_CODEGEN=off`` turns compiling off for the
whole process whatever ``cec.codegen`` says.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import casadi as ca

from tracking.controllers.cec.problem import CecProblem
from tracking.core.codegen import (
    COMPILER_ENV,
    DEFAULT_COMPILERS,
    FLAGS,
    NATIVE,
    SWITCH_ENV,
    cache_root,
    compile_c,
    cpu_target,
    find_compiler,
    key_fields,
    switched_off,
)

CACHE_ENV = "TRACKING_CEC_CACHE"
COMPILED_BY_DEFAULT = ("fatrop", "rti")  # the solvers codegen=auto compiles

_log = logging.getLogger("tracking")
_warned: set[str] = set()  # the fallback's reasons already logged in this process


def cache_dir() -> Path:
    """Where compiled libraries are kept (see the module docstring)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    return cache_root() / "cec"


def enabled(codegen: str, plugin: str) -> bool:
    """Whether ``cec.codegen`` asks for the solver ``plugin`` compiled in this process:
    ``on`` every plugin, ``auto`` only FATROP and the real-time iteration (where compiling
    pays, see CecOptions)."""
    if switched_off():
        return False
    return codegen == "on" or (codegen == "auto" and plugin in COMPILED_BY_DEFAULT)


def cache_key(problem: CecProblem, plugin: str, hessian: str, compiler: str) -> str:
    """The hash that names one library (see the module docstring)."""
    nlp = ca.Function("cec_nlp", [problem.w, problem.p], [problem.f, problem.g])
    text = json.dumps({"nlp": hashlib.sha256(nlp.serialize().encode()).hexdigest(),
                       "plugin": plugin, "hessian": hessian, **key_fields(compiler)},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def library_path(problem: CecProblem, plugin: str, hessian: str) -> Path | None:
    """The cached library's path for this problem (it may not exist yet), or None (and
    the one warning) when no compiler is found."""
    compiler = find_compiler()
    if compiler is None:
        named = os.environ.get(COMPILER_ENV)
        warn_once(f"no C compiler found ({COMPILER_ENV}={named!r})" if named else
                  f"no C compiler found ({', '.join(DEFAULT_COMPILERS)} not on PATH)")
        return None
    key = cache_key(problem, plugin, hessian, compiler)
    return cache_dir() / f"cec_{plugin}_{key}.so"


def compile_library(solver: ca.Function, target: Path) -> bool:
    """Write the C of ``solver``'s functions and compile it to ``target`` (atomically:
    a temporary file renamed, so concurrent processes never load half a library; a
    second process asking for it meanwhile waits, then finds it made: the bench's
    workers meet the same problem shapes at the same time); False (and the one warning)
    when the compiler fails."""
    compiler = find_compiler()
    failed = compile_c(solver.generate_dependencies, target, compiler, "CEC's NLP")
    if failed is not None:
        warn_once(f"the C compiler {compiler} failed: {failed}")
        return False
    return True


def warn_once(reason: str) -> None:
    """The fallback's one line on stderr (logger ``tracking``), once per process."""
    if reason not in _warned and not _warned:
        _log.warning("CEC: %s; using the interpreted NLP functions (slower, same "
                     "solutions)", reason)
    _warned.add(reason)


__all__ = ["CACHE_ENV", "COMPILED_BY_DEFAULT", "COMPILER_ENV", "FLAGS", "NATIVE", "SWITCH_ENV",
           "cache_dir", "cache_key", "compile_library", "cpu_target", "enabled",
           "find_compiler", "library_path", "warn_once"]
