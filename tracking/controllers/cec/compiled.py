"""Generated and compiled C for CEC's NLP functions, cached on disk (``cec.codegen``).

A solver built on the symbolic NLP evaluates its functions (the constraints, their
Jacobian, the Hessian of the Lagrangian) in CasADi's virtual machine. Here CasADi writes
those functions as C (``generate_dependencies``), a C compiler builds a shared library
(``FLAGS``, and ``NATIVE`` for this CPU where the compiler reports what that means:
:func:`cpu_target`), and the solver is built on the library instead (``nlpsol(name, plugin,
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

import contextlib
import functools
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import casadi as ca

from tracking.controllers.cec.problem import CecProblem
from tracking.core.files import exclusive

FLAGS = ("-O1", "-shared", "-fPIC")  # -O2 compiles slower for no measured gain; -O0 none
# Code for this machine's CPU where the compiler can say what that is (gcc's
# "-Q --help=target"): the MuJoCo NLP's solve 10 % faster at the same compile time
# (measured: -O1 -march=native 0.90x -O1's median, -O3 0.94x at 4x the compile). What it
# resolves to is in the cache key, so a shared cache never hands one CPU's library to
# another.
NATIVE = "-march=native"
COMPILER_ENV = "TRACKING_CC"
CACHE_ENV = "TRACKING_CEC_CACHE"
SWITCH_ENV = "TRACKING_CEC_CODEGEN"  # "off": no compiling in this process
DEFAULT_COMPILERS = ("gcc", "cc")
COMPILED_BY_DEFAULT = ("fatrop",)  # the plugins codegen=auto compiles

_log = logging.getLogger("tracking")
_warned: set[str] = set()  # the fallback's reasons already logged in this process
_lock = threading.Lock()  # generate_dependencies writes into the working directory


def cache_dir() -> Path:
    """Where compiled libraries are kept (see the module docstring)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache")
    return Path(base) / "tracking" / "cec"


def find_compiler() -> str | None:
    """The C compiler's path: ``$TRACKING_CC`` (a name or a path; None if it is not
    found), else the first of ``DEFAULT_COMPILERS`` on the PATH."""
    named = os.environ.get(COMPILER_ENV)
    for name in (named,) if named else DEFAULT_COMPILERS:
        path = shutil.which(name)
        if path:
            return path
    return None


@functools.cache
def cpu_target(compiler: str) -> tuple[tuple[str, ...], str]:
    """The CPU flags for ``compiler`` (``NATIVE``, or none when the compiler cannot
    report what it means) and what they resolve to: every target option and its value."""
    try:
        proc = subprocess.run([compiler, NATIVE, "-Q", "--help=target"], capture_output=True,
                              text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return (), ""
    if proc.returncode != 0 or "-march=" not in proc.stdout:
        return (), ""
    lines = [" ".join(line.split()) for line in proc.stdout.splitlines()
             if line.strip().startswith("-m")]
    return (NATIVE,), hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16]


def enabled(codegen: str, plugin: str) -> bool:
    """Whether ``cec.codegen`` asks for the solver ``plugin`` compiled in this process:
    ``on`` every plugin, ``auto`` only FATROP (where compiling pays, see CecOptions)."""
    if os.environ.get(SWITCH_ENV, "").lower() == "off":
        return False
    return codegen == "on" or (codegen == "auto" and plugin in COMPILED_BY_DEFAULT)


def cache_key(problem: CecProblem, plugin: str, hessian: str, compiler: str) -> str:
    """The hash that names one library (see the module docstring)."""
    nlp = ca.Function("cec_nlp", [problem.w, problem.p], [problem.f, problem.g])
    flags, cpu = cpu_target(compiler)
    text = json.dumps({"nlp": hashlib.sha256(nlp.serialize().encode()).hexdigest(),
                       "plugin": plugin, "hessian": hessian, "compiler": compiler,
                       "flags": FLAGS + flags, "cpu": cpu, "casadi": ca.__version__},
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
    second process asking for it meanwhile waits, then finds it made); False (and the one
    warning) when the compiler fails."""
    target.parent.mkdir(parents=True, exist_ok=True)
    # one process compiles a library at a time; the others wait for it and load it (the
    # bench's workers meet the same problem shapes at the same time)
    with exclusive(target.with_suffix(".lock")):
        return target.exists() or _compile(solver, target)


def _compile(solver: ca.Function, target: Path) -> bool:
    compiler = find_compiler()
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        with _lock, contextlib.chdir(tmp):  # CasADi takes a bare file name only
            solver.generate_dependencies("cec_nlp.c")
        out = Path(tmp) / target.name
        start = time.perf_counter()
        _log.info("compiling CEC's NLP to %s (once per problem) ...", target)
        proc = subprocess.run([compiler, *FLAGS, *cpu_target(compiler)[0],
                               str(Path(tmp) / "cec_nlp.c"), "-o", str(out)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            warn_once(f"the C compiler {compiler} failed: {lines[-1] if lines else '?'}")
            return False
        os.replace(out, target)
        _log.info("compiled in %.1f s", time.perf_counter() - start)
    return True


def warn_once(reason: str) -> None:
    """The fallback's one line on stderr (logger ``tracking``), once per process."""
    if reason not in _warned and not _warned:
        _log.warning("CEC: %s; using the interpreted NLP functions (slower, same "
                     "solutions)", reason)
    _warned.add(reason)


__all__ = ["CACHE_ENV", "COMPILED_BY_DEFAULT", "COMPILER_ENV", "FLAGS", "NATIVE", "SWITCH_ENV",
           "cache_dir", "cache_key", "compile_library", "enabled", "find_compiler",
           "cpu_target", "library_path", "warn_once"]
