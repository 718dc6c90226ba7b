"""Compiling CasADi's generated C: the compiler, its flags, the on-disk cache, and small
numeric functions loaded back compiled.

CasADi evaluates a symbolic function in its virtual machine, one instruction at a time.
The same function written as C (``generate``) and compiled runs the same operations in the
same order far faster: the identified model's swept path for a batch of poses is a few
times cheaper compiled, with the loop over poses in C (:func:`compiled_batch`). CEC's NLP libraries
(:mod:`tracking.controllers.cec.compiled`) are built with the same compiler, flags and
cache.

* The compiler is ``$TRACKING_CC`` if set, else ``gcc``, else ``cc``; none found (or a
  failed compile) means the interpreted function, never an error.
* ``FLAGS``, plus ``NATIVE`` (code for this CPU) where the compiler reports what that
  resolves to (:func:`cpu_target`); the resolved target is in every cache key, so a cache
  shared by several machines never hands one CPU's library to another.
* The cache is ``$XDG_CACHE_HOME/tracking/`` (``~/.cache/tracking/``); a library is
  written to a temporary file and renamed, one process compiling it while the others
  wait for it (:func:`tracking.core.files.exclusive`).
* ``TRACKING_CEC_CODEGEN=off`` turns compiling off for the whole process (every compiled
  function, CEC's included).
"""

from __future__ import annotations

import contextlib
import ctypes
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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from tracking.core.files import exclusive

FLAGS = ("-O1", "-shared", "-fPIC")  # -O2 compiles slower for no measured gain; -O0 none
# Code for this machine's CPU where the compiler can say what that is (gcc's
# "-Q --help=target"): the MuJoCo NLP's solve 10 % faster at the same compile time
# (measured: -O1 -march=native 0.90x -O1's median, -O3 0.94x at 4x the compile).
NATIVE = "-march=native"
COMPILER_ENV = "TRACKING_CC"
SWITCH_ENV = "TRACKING_CEC_CODEGEN"  # "off": no compiling in this process
DEFAULT_COMPILERS = ("gcc", "cc")
# Small functions keep the virtual machine's arithmetic to the bit: no fused multiply-add.
EXACT = ("-ffp-contract=off",)

_log = logging.getLogger("tracking")
_lock = threading.Lock()  # generate_dependencies writes into the working directory


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/tracking`` (``~/.cache/tracking``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache")
    return Path(base) / "tracking"


def switched_off() -> bool:
    """Whether ``TRACKING_CEC_CODEGEN=off`` turns compiling off in this process."""
    return os.environ.get(SWITCH_ENV, "").lower() == "off"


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
    report what it means) and what they resolve to: a hash of every target option and its
    value."""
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


def key_fields(compiler: str, extra_flags: tuple[str, ...] = ()) -> dict:
    """What every library's key holds besides its function: the compiler, the flags, the
    CPU target they resolve to and the CasADi version."""
    flags, cpu = cpu_target(compiler)
    return {"compiler": compiler, "flags": list(FLAGS + extra_flags + flags), "cpu": cpu,
            "casadi": ca.__version__}


def compile_c(write: Callable[[str], None], target: Path, compiler: str, what: str,
              extra_flags: tuple[str, ...] = (), level: int = logging.INFO) -> str | None:
    """Compile the C that ``write(file_name)`` writes into the working directory (of
    ``what``, for the log) to the shared library ``target``, atomically (a temporary
    file renamed; a second process asking for it meanwhile waits, then finds it made).
    None on success, else the compiler's last line of complaint. It is logged at
    ``level`` (a compile of seconds is worth a line; one of a split second is not)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with exclusive(target.with_suffix(".lock")):
        if target.exists():
            return None
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            with _lock, contextlib.chdir(tmp):  # CasADi takes a bare file name only
                write("gen.c")
            out = Path(tmp) / target.name
            start = time.perf_counter()
            _log.log(level, "compiling %s to %s (once per cache) ...", what, target)
            # extra flags after the source: libraries to link (-l) must follow it
            proc = subprocess.run([compiler, *FLAGS, *cpu_target(compiler)[0],
                                   str(Path(tmp) / "gen.c"), "-o", str(out), *extra_flags],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                lines = (proc.stderr or proc.stdout).strip().splitlines()
                return lines[-1] if lines else "?"
            os.replace(out, target)
            _log.log(level, "compiled in %.1f s", time.perf_counter() - start)
    return None


_BATCH_C = """
/* {name} on m rows [input 0, input 1, ...] of {stride} numbers each at `in`, the output
   of row i at out + i * {n_out} (tracking.core.codegen.Batch) */
void {name}_batch(const casadi_real* in, casadi_real* out, casadi_int m) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int iw[{sz_iw}];
  casadi_real w[{sz_w}];
  casadi_int i;
  for (i = 0; i < m; ++i) {{
{set_args}
    res[0] = out + {n_out} * i;
    {name}(arg, res, iw, w, 0);
  }}
}}
"""
ROWS = 64  # rows a Batch keeps buffers for (a filter's candidates, GPI's refined controls)


_LIBRARY_LOCKS: dict[str, threading.Lock] = {}


class _Loaded:
    """A compiled function of dense inputs and one dense output loaded from ``path``: its
    entry ``<name>_<ENTRY>`` with ``ARGTYPES`` and ``RESTYPE``, its input sizes, their
    columns in one flat row and its output size."""

    ENTRY = ""
    ARGTYPES: list = []
    RESTYPE: Any = None

    def __init__(self, path: Path, fn: ca.Function):
        if not fn.sparsity_out(0).is_dense() or fn.n_out() != 1:
            raise ValueError(f"{fn.name()}: a compiled {type(self).__name__} needs one "
                             f"dense output")
        self.sizes = [fn.size1_in(j) * fn.size2_in(j) for j in range(fn.n_in())]
        self.n_out = fn.size1_out(0) * fn.size2_out(0)
        self._cols = np.cumsum([0, *self.sizes])
        self._lib = ctypes.CDLL(str(path))  # kept: the function lives in it
        self._fn = getattr(self._lib, f"{fn.name()}_{self.ENTRY}")
        self._fn.argtypes = self.ARGTYPES
        self._fn.restype = self.RESTYPE
        # The C's buffers are the library's (dlopen gives every load of one file the same
        # copy): one lock per file.
        self._lock = _LIBRARY_LOCKS.setdefault(str(Path(path).resolve()), threading.Lock())


class Batch(_Loaded):
    """A compiled function of dense inputs and one dense output, evaluated on the rows of
    its inputs in one C loop: ``batch(a_1, ..., a_k)`` with a_j of shape (m, size_j)
    returns (m, output size), the output's entries in column-major order (CasADi's). Up
    to ``ROWS`` rows go through buffers made once (a call costs a few µs)."""

    ENTRY = "batch"
    ARGTYPES = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong]

    def __init__(self, path: Path, fn: ca.Function):
        super().__init__(path, fn)
        self._in = np.empty((ROWS, int(self._cols[-1])))
        self._out = np.empty((ROWS, self.n_out))
        self._ptrs = (self._in.ctypes.data, self._out.ctypes.data)

    def __call__(self, *arrays) -> np.ndarray:
        m = len(arrays[0])
        if len(arrays) != len(self.sizes) or any(
                np.shape(a) != (m, size) for a, size in zip(arrays, self.sizes, strict=True)):
            raise ValueError(f"expected rows of sizes {self.sizes}, got "
                             f"{[np.shape(a) for a in arrays]}")
        if m > ROWS:
            rows = np.concatenate([np.asarray(a, dtype=np.float64) for a in arrays], axis=1)
            out = np.empty((m, self.n_out))
            self._fn(rows.ctypes.data, out.ctypes.data, m)
            return out
        c = self._cols
        with self._lock:
            for j, a in enumerate(arrays):
                self._in[:m, c[j]:c[j + 1]] = a
            self._fn(self._ptrs[0], self._ptrs[1], m)
            return self._out[:m].copy()


def _generate(fn: ca.Function, name: str) -> tuple[np.ndarray, dict[str, int]]:
    """The C of ``fn`` into the file ``name``; its inputs' offsets in one flat array (the
    last is their total size) and its work sizes (at least 1 each, as C arrays need)."""
    fn.generate(name, {"with_header": False})
    sizes = [fn.size1_in(j) * fn.size2_in(j) for j in range(fn.n_in())]
    work = {"sz_arg": fn.sz_arg(), "sz_res": fn.sz_res(), "sz_iw": fn.sz_iw(),
            "sz_w": fn.sz_w()}
    return np.cumsum([0, *sizes]), {k: max(int(v), 1) for k, v in work.items()}


def _write_batch(fn: ca.Function, name: str) -> None:
    """The C of ``fn`` and of its row loop (``_BATCH_C``) into the file ``name``."""
    offsets, work = _generate(fn, name)
    set_args = "\n".join(f"    arg[{j}] = in + {offsets[-1]} * i + {offsets[j]};"
                         for j in range(len(offsets) - 1))
    with open(name, "a") as fh:
        fh.write(_BATCH_C.format(
            name=fn.name(), n_out=fn.size1_out(0) * fn.size2_out(0), set_args=set_args,
            stride=int(offsets[-1]), **work))


@functools.lru_cache(maxsize=256)
def _loaded(path: str, fn: ca.Function) -> Batch:
    return Batch(Path(path), fn)


def compiled_batch(fn: ca.Function, kind: str) -> Batch | None:
    """``fn`` (dense inputs, one dense output) compiled with a loop over rows
    (:class:`Batch`, cached under ``cache_root()/kind``, keyed by its serialized
    expression and :func:`key_fields`), or None where compiling is off, no compiler is
    found or the compile fails (said once on the logger ``tracking``). It computes the
    same bits as ``fn`` in CasADi's virtual machine (``EXACT``: no fused multiply-add)."""
    compiler = None if switched_off() else find_compiler()
    if compiler is None:
        return None
    text = json.dumps({"fn": hashlib.sha256(fn.serialize().encode()).hexdigest(),
                       "batch": _BATCH_C, **key_fields(compiler, EXACT)}, sort_keys=True)
    key = hashlib.sha256(text.encode()).hexdigest()[:20]
    target = cache_root() / kind / f"{fn.name()}_{key}.so"
    if not target.exists():
        failed = compile_c(lambda name: _write_batch(fn, name), target, compiler,
                           fn.name(), EXACT, logging.DEBUG)
        if failed is not None:
            _warn_once(f"the C compiler {compiler} failed on {fn.name()}: {failed}")
            return None
    return _loaded(str(target), fn)


_CALL_C = """
/* {name} on one dense argument list [input 0, input 1, ...] at `in`, its output at `out`;
   returns {name}'s flag (0: success). Work buffers are static: one call at a time
   (tracking.core.codegen.Call holds the library's lock, shared by every Call on it). */
static const casadi_real* {name}_arg[{sz_arg}];
static casadi_real* {name}_res[{sz_res}];
static casadi_int {name}_iw[{sz_iw}];
static casadi_real {name}_w[{sz_w}];
int {name}_call(const casadi_real* in, casadi_real* out) {{
{set_args}
  {name}_res[0] = out;
  return {name}({name}_arg, {name}_res, {name}_iw, {name}_w, 0);
}}
"""


class Call(_Loaded):
    """A compiled function of dense inputs and one dense output, called on one set of
    inputs: ``call(a_1, ..., a_k)`` returns (flag, output), flag the function's own (0:
    success; a failed solver inside it, for one), through ctypes (a few µs a call)."""

    ENTRY = "call"
    ARGTYPES = [ctypes.c_void_p, ctypes.c_void_p]
    RESTYPE = ctypes.c_int

    def __init__(self, path: Path, fn: ca.Function):
        super().__init__(path, fn)
        self._in = np.empty(int(self._cols[-1]))
        self._out = np.empty(self.n_out)
        self._ptrs = (self._in.ctypes.data, self._out.ctypes.data)

    def __call__(self, *arrays) -> tuple[int, np.ndarray]:
        c = self._cols
        with self._lock:
            for j, a in enumerate(arrays):
                self._in[c[j]:c[j + 1]] = a
            self._out[:] = np.nan
            flag = self._fn(self._ptrs[0], self._ptrs[1])
            return int(flag), self._out.copy()


def _write_call(fn: ca.Function, name: str) -> None:
    """The C of ``fn`` and of its one-call entry (``_CALL_C``) into the file ``name``."""
    offsets, work = _generate(fn, name)
    set_args = "\n".join(f"  {fn.name()}_arg[{j}] = in + {offsets[j]};"
                         for j in range(len(offsets) - 1))
    with open(name, "a") as fh:
        fh.write(_CALL_C.format(name=fn.name(), set_args=set_args, **work))


def casadi_solver_flags(*libraries: str) -> tuple[str, ...]:
    """Compiler flags for generated C that calls solvers bundled in CasADi's wheel (their
    headers, and ``libraries``, e.g. ``daqp``, linked from the wheel's directory)."""
    root = Path(ca.__file__).parent
    return (f"-I{root / 'include'}", f"-L{root}", *(f"-l{lib}" for lib in libraries),
            f"-Wl,-rpath,{root}")


def compiled_call(fn: ca.Function, kind: str, extra_flags: tuple[str, ...] = (),
                  directory: Path | None = None) -> Call | None:
    """``fn`` (dense inputs, one dense output) compiled for single calls (:class:`Call`,
    cached under ``directory``, else ``cache_root()/kind``, keyed by its serialized
    expression and :func:`key_fields`, ``extra_flags`` included), or None where compiling
    is off, no compiler is found or the compile fails (said once on the logger
    ``tracking``)."""
    compiler = None if switched_off() else find_compiler()
    if compiler is None:
        return None
    text = json.dumps({"fn": hashlib.sha256(fn.serialize().encode()).hexdigest(),
                       "call": _CALL_C, **key_fields(compiler, extra_flags)}, sort_keys=True)
    key = hashlib.sha256(text.encode()).hexdigest()[:20]
    target = (directory or cache_root() / kind) / f"{fn.name()}_{key}.so"
    if not target.exists():
        failed = compile_c(lambda name: _write_call(fn, name), target, compiler, fn.name(),
                           extra_flags)
        if failed is not None:
            _warn_once(f"the C compiler {compiler} failed on {fn.name()}: {failed}")
            return None
    return Call(target, fn)


@functools.lru_cache(maxsize=16)
def compiled_library(source: str, kind: str, name: str, what: str,
                     extra_flags: tuple[str, ...] = EXACT) -> ctypes.CDLL | None:
    """Hand-written C ``source`` compiled to a shared library (cached under
    ``cache_root()/kind/name_<key>.so``, keyed by the source and :func:`key_fields`) and
    loaded, or None where compiling is off, no compiler is found or the compile fails
    (said once on the logger ``tracking``: the caller falls back to numpy). The answer is
    kept for the process (``compiled_library.cache_clear()`` asks again, after the switch
    or the compiler changed)."""
    compiler = None if switched_off() else find_compiler()
    if compiler is None:
        return None
    text = json.dumps({"c": source, **key_fields(compiler, extra_flags)}, sort_keys=True)
    target = cache_root() / kind / f"{name}_{hashlib.sha256(text.encode()).hexdigest()[:20]}.so"
    if not target.exists():

        def write(file_name: str) -> None:
            with open(file_name, "w") as fh:
                fh.write(source)

        failed = compile_c(write, target, compiler, what, extra_flags, logging.DEBUG)
        if failed is not None:
            _warn_once(f"the C compiler {compiler} failed on {what}: {failed}", "numpy")
            return None
    return ctypes.CDLL(str(target))


_warned: set[str] = set()


def _warn_once(reason: str, fallback: str = "the interpreted function") -> None:
    if reason not in _warned:
        _log.warning("%s; using %s (slower, same results)", reason, fallback)
    _warned.add(reason)


__all__ = ["COMPILER_ENV", "DEFAULT_COMPILERS", "EXACT", "FLAGS", "NATIVE", "SWITCH_ENV",
           "Batch", "Call", "cache_root", "casadi_solver_flags", "compile_c", "compiled_batch",
           "compiled_call", "compiled_library", "cpu_target",
           "find_compiler", "key_fields", "switched_off"]
