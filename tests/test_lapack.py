"""`promp._lapack`: scipy's LAPACK routines through their pointers give the f2py wrappers' bits."""

import numpy as np
import pytest
from scipy.linalg import lapack

from handover_sim.promp import _lapack


def _spd_stack(rng, M, n):
    X = rng.standard_normal((M, n, n + 3))
    P = X @ np.swapaxes(X, 1, 2) / n
    return P + np.triu(rng.standard_normal((M, n, n)), 1)  # other values above the diagonal: not read


def _colmajor(P):
    """A stack whose a[m] is the column-major storage of P[m] (a[m] = P[m]^T), C-contiguous."""
    return np.swapaxes(P, 1, 2).copy()  # a fresh array, never a view of P


def _same_bits(a, b):
    return a.shape == b.shape and np.array_equal(np.ascontiguousarray(a).view(np.int64),
                                                 np.ascontiguousarray(b).view(np.int64))


@pytest.fixture(params=[True, False], ids=["pointers", "f2py"])
def route(request, monkeypatch):
    if request.param and not _lapack.USE_POINTERS:
        pytest.skip("scipy.linalg.cython_lapack's pointers are not available")
    monkeypatch.setattr(_lapack, "USE_POINTERS", request.param)
    return request.param


@pytest.mark.parametrize("n", [1, 7, 33, 61, 64, 121])
def test_potrf_gives_the_wrappers_bits(route, n):
    rng = np.random.default_rng(n)
    P = _spd_stack(rng, 6, n)
    a = _colmajor(P)
    info = _lapack.potrf_lower(a)
    assert not info.any()
    for m in range(P.shape[0]):
        ref, ref_info = lapack.dpotrf(P[m], lower=1, clean=1)
        assert ref_info == 0 and _same_bits(np.tril(a[m].T), ref)
    # the calibration's dtrtri (the f2py wrapper, "U", of L^T) reads no entry below the diagonal:
    # `calibrate._posteriors` leaves other values there
    L = np.tril(np.swapaxes(a, 1, 2))
    for m in range(P.shape[0]):
        other = L[m].T + np.tril(rng.standard_normal((n, n)), -1)
        assert _same_bits(np.triu(lapack.dtrtri(other, lower=0)[0]), lapack.dtrtri(L[m].T, lower=0)[0])


def test_potrf_reports_each_failure(route):
    rng = np.random.default_rng(0)
    P = _spd_stack(rng, 4, 10)
    P[2, 4, 4] = -1.0  # leading minor 5 not positive definite
    info = _lapack.potrf_lower(_colmajor(P))
    assert info[2] == lapack.dpotrf(P[2], lower=1)[1] == 5
    assert not np.delete(info, 2).any()


def test_a_stack_in_another_layout_is_refused():
    a = np.zeros((3, 5, 5))
    with pytest.raises(ValueError, match="C-contiguous"):
        _lapack.potrf_lower(np.swapaxes(a, 1, 2))
    with pytest.raises(ValueError, match="float64"):
        _lapack.potrf_lower(a.astype(np.float32))


@pytest.mark.parametrize("n", [1, 7, 61, 200])
def test_potri_gives_the_wrappers_bits(route, n):
    rng = np.random.default_rng(100 + n)
    P = _spd_stack(rng, 4, n)
    a = _colmajor(P)
    assert not _lapack.potrf_lower(a).any()
    L = np.tril(np.swapaxes(a, 1, 2))
    assert not _lapack.potri_lower(a).any()
    for m in range(P.shape[0]):
        ref, info = lapack.dpotri(L[m], lower=1)
        assert info == 0 and _same_bits(np.tril(a[m].T), np.tril(ref))


def test_the_ems_posterior_inverse_gives_the_wrappers_bits(route):
    """`learn._chol_inv` through `_lapack` (so that the EM's per-demo posteriors can run on threads)
    returns what the f2py wrappers gave it, bit for bit: log det from potrf's factor, the inverse
    mirrored from potri's lower triangle, in the same memory layout (later products round by it)."""
    from handover_sim.promp import learn
    from handover_sim.promp.gaussian import logdet_from_chol

    rng = np.random.default_rng(7)
    X = rng.standard_normal((120, 130))
    P = X @ X.T / 120
    c, info = lapack.dpotrf(P, lower=1, clean=1, overwrite_a=0)
    inv, info2 = lapack.dpotri(c, lower=1)
    assert info == info2 == 0
    inv = inv + inv.T
    inv[np.diag_indices_from(inv)] *= 0.5
    ld, got = learn._chol_inv(P, "test matrix")
    assert ld == float(logdet_from_chol(c))
    assert _same_bits(got, inv) and got.flags["C_CONTIGUOUS"] == inv.flags["C_CONTIGUOUS"]
    h = rng.standard_normal(120)
    assert _same_bits(got @ h, inv @ h)
