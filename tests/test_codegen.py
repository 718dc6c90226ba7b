"""Compiled small functions (tracking/core/codegen.py): the identified model's swept path
compiled with its loop over poses in C computes the interpreted function's bits, is
cached by its expression, and falls back to the interpreted function when the compiler
fails."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from tracking.core import codegen
from tracking.plants.actuated import ActuatedUnicycle, _path_function

MODEL = ActuatedUnicycle(radius=0.033, track=0.13, J_sigma=0.0051, J_delta=0.0049,
                         tau_max=0.645, k_v=0.0925, g_v=0.995, g_w=0.997, g_wv=0.0216)


@pytest.fixture
def compiling(tmp_path, monkeypatch):
    """Compiling on (the suite turns it off), into an empty cache under ``tmp_path``."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(codegen.SWITCH_ENV, raising=False)
    monkeypatch.delenv(codegen.COMPILER_ENV, raising=False)
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler on PATH: the compiled path cannot be built here")
    return tmp_path / "tracking" / "paths"


def _rows(m: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0.0, 2.0, (m, 3)), rng.uniform(-1.0, 1.0, (m, 2)),
            rng.uniform(-1.0, 1.0, (m, 2)))


def test_the_compiled_path_is_the_interpreted_one_to_the_bit(compiling, monkeypatch):
    monkeypatch.setenv(codegen.SWITCH_ENV, "off")
    interpreted = _path_function(MODEL, 0.5, 4)
    monkeypatch.delenv(codegen.SWITCH_ENV)
    fast = _path_function(MODEL, 0.5, 4)
    assert isinstance(fast, codegen.Batch)
    assert len(list(compiling.glob("*.so"))) == 1
    for m in (1, 7, 300):
        x, u, up = _rows(m, seed=m)
        out = fast(x, u, up)
        assert out.shape == (m, 12)
        np.testing.assert_array_equal(out, interpreted(x, u, up))
        numpy_path = np.stack(MODEL.path(x, u, up, 0.5, 4), axis=-2).reshape(m, 12)
        np.testing.assert_allclose(out, numpy_path, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="rows of sizes"):
        fast(*_rows(3)[:2], np.zeros((3, 3)))


def test_a_changed_model_compiles_another_library_and_the_same_one_loads(compiling):
    _path_function(MODEL, 0.5, 4)
    _path_function(MODEL, 0.5, 4)
    assert len(list(compiling.glob("*.so"))) == 1
    other = dataclasses.replace(MODEL, k_v=0.1)
    x, u, up = _rows(5)
    a = _path_function(MODEL, 0.5, 4)(x, u, up)
    b = _path_function(other, 0.5, 4)(x, u, up)
    assert len(list(compiling.glob("*.so"))) == 2 and not np.array_equal(a, b)


def test_a_failing_compiler_leaves_the_interpreted_path_and_says_so_once(
        compiling, tmp_path, monkeypatch, caplog):
    fake = tmp_path / "failing-cc"
    fake.write_text("#!/bin/sh\necho 'fake: cannot compile' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv(codegen.COMPILER_ENV, str(fake))
    monkeypatch.setattr(codegen, "_warned", set())
    with caplog.at_level(logging.WARNING, logger="tracking"):
        first = _path_function(MODEL, 0.5, 3)
        _path_function(MODEL, 0.5, 3)
    assert not isinstance(first, codegen.Batch)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "fake: cannot compile" in warnings[0]
    x, u, up = _rows(4)
    np.testing.assert_allclose(first(x, u, up), np.stack(MODEL.path(x, u, up, 0.5, 3),
                                                         axis=-2).reshape(4, 9), atol=1e-12)
    assert not list(compiling.glob("*.so"))


def test_a_model_with_a_compiled_path_is_pickled_and_copied_without_it(compiling):
    import copy
    import pickle

    x, u, up = _rows(3)
    before = MODEL.path_array(x, u, up, 0.5, 4)
    assert isinstance(MODEL.__dict__["_path_functions"][(0.5, 4)], codegen.Batch)
    for twin in (pickle.loads(pickle.dumps(MODEL)), copy.deepcopy(MODEL)):
        assert twin == MODEL and "_path_functions" not in twin.__dict__
        np.testing.assert_array_equal(twin.path_array(x, u, up, 0.5, 4), before)
