"""The kernels' eager compilation, the cold compilation shared with helper processes, the dot."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import hrqp
from hrqp import _numba
from hrqp._numba import CLAIMS_ENV, F1, JOBS_ENV, ColdCompile, kernel, row_dot
from hrqp.errors import ParameterError

ROOT = Path(hrqp.__file__).resolve().parent.parent


def test_each_kernel_is_claimed_by_exactly_one_process(tmp_path):
    first, second = ColdCompile(str(tmp_path)), ColdCompile(str(tmp_path))
    owners = [(first.owns(i), second.owns(i)) for i in range(6)]
    assert all(a != b for a, b in owners)
    assert not ColdCompile(str(tmp_path / "gone")).owns(0)  # the importer cleaned up


def test_a_deferred_kernel_is_compiled_at_the_end_with_its_signatures_only(tmp_path, monkeypatch):
    # A session in which another process claimed every kernel: this one defers them all.
    session = ColdCompile(str(tmp_path))
    session.helpers = [subprocess.Popen([sys.executable, "-c", "pass"])]
    index = next(_numba._count)
    for i in range(index, index + 4):
        (tmp_path / str(i)).touch()
    monkeypatch.setattr(_numba, "_count", iter(range(index, index + 4)))
    monkeypatch.setattr(_numba, "_session", session)

    @kernel((F1,))
    def total(x):
        s = 0.0
        for v in x:
            s += v
        return s

    assert not total.signatures  # deferred: nothing compiled yet
    _numba.finish_cold_compile()
    assert _numba._session is None
    assert len(total.signatures) == 1
    assert total(np.arange(4.0)) == 6.0
    with pytest.raises(TypeError):  # as numba.njit(signatures): no compile at call time
        total(np.arange(4))
    assert not tmp_path.exists()  # the claims are cleaned up


def test_a_warm_or_single_job_compile_starts_no_helpers(monkeypatch, tmp_path):
    cold = SimpleNamespace(stats=SimpleNamespace(cache_misses={"sig": 1}, cache_path=str(tmp_path)))
    warm = SimpleNamespace(stats=SimpleNamespace(cache_misses={}, cache_path=str(tmp_path)))
    monkeypatch.setenv(JOBS_ENV, "2")
    assert _numba._start_helpers(warm) is None
    monkeypatch.setenv(JOBS_ENV, "1")
    assert _numba._start_helpers(cold) is None
    missing = str(tmp_path / "not-written")  # numba could not write its cache there
    unwritable = SimpleNamespace(stats=SimpleNamespace(cache_misses={"sig": 1}, cache_path=missing))
    monkeypatch.setenv(JOBS_ENV, "2")
    assert _numba._start_helpers(unwritable) is None


@pytest.mark.parametrize("value", ["0", "two", "-1", "1.5"])
def test_a_bad_job_count_is_a_typed_error_naming_the_variable(monkeypatch, value):
    monkeypatch.setenv(JOBS_ENV, value)
    with pytest.raises(ParameterError, match=JOBS_ENV):
        _numba._jobs()


def test_a_helper_compiles_only_the_kernels_it_claims(tmp_path):
    """A helper process on a cold cache, every kernel but one claimed by others: it compiles
    that one alone into the cache (the others stay uncompiled, for their claimants)."""
    claims, cache = tmp_path / "claims", tmp_path / "cache"
    claims.mkdir()
    for i in range(1, 1000):  # all but kernel 0, the first declared (_validation._finite)
        (claims / str(i)).touch()
    env = {**os.environ, CLAIMS_ENV: str(claims), "NUMBA_CACHE_DIR": str(cache)}
    code = (
        f"import sys; sys.path.insert(0, {str(ROOT)!r}); import hrqp; "
        "from hrqp._validation import _finite; from hrqp.kinematics import _planar_forward; "
        "print(len(_finite.signatures), len(_planar_forward.signatures))"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2", "0"]
    cached = {p.name.split("-")[0] for p in cache.rglob("*.nbi")}
    assert cached == {"_validation._finite"}


def test_row_dot_is_the_exact_dot_to_rounding_and_keeps_nan_and_inf():
    """The vector-lane dot product (fast-math reassociation) against an exact sum (math.fsum
    of the products), at lengths around the lane widths, and NaN/inf still propagate."""
    rng = np.random.default_rng(5)
    for n in (0, 1, 3, 4, 5, 7, 8, 9, 31, 1000, 1001):
        a, v = rng.normal(size=(3, n + 2)), rng.normal(size=n + 2)
        exact = math.fsum(a[1, j] * v[j] for j in range(n))
        bound = 2 * n * np.finfo(float).eps * float(np.abs(a[1, :n]) @ np.abs(v[:n])) + 1e-300
        assert abs(row_dot(a, 1, v, n) - exact) <= bound
    a, v = np.ones((1, 16)), np.ones(16)
    v[9] = np.nan
    assert math.isnan(row_dot(a, 0, v, 16))
    v[9] = np.inf
    assert row_dot(a, 0, v, 16) == np.inf
