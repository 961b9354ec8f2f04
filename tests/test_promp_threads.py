"""The per-demo thread pool of the EM: same results bit for bit, errors raised, bad settings refused."""

import threading
import time

import numpy as np
import pytest

import oracle_promp as O
from handover_sim.errors import InvalidInputError
from handover_sim.promp import ProMP
from handover_sim.promp._threads import get_threads, per_item, set_threads


@pytest.fixture
def two_threads():
    old = set_threads(2)
    yield
    set_threads(old)


def _demos():
    rng = np.random.default_rng(3)
    mu, Sigma = O.smooth_prior(rng, 3, 8, n_factors=2)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=np.full(3, 1e-4),
                              durations=rng.uniform(1.0, 1.5, 9), dt=0.01, N=8)
    return demos


def _threads_seen(monkeypatch, module) -> set:
    """The threads that run ``module.per_item``'s items from now on (the set fills as they run).
    The first item sleeps a little, so that whoever takes it leaves the others to a second thread."""
    seen = set()
    real = module.per_item

    def item(fn, i):
        seen.add(threading.get_ident())
        if i == 0:
            time.sleep(0.005)
        fn(i)

    monkeypatch.setattr(module, "per_item", lambda fn, n, parallel=True: real(lambda i: item(fn, i), n, parallel))
    return seen


def test_em_with_two_threads_is_bit_identical(monkeypatch):
    from handover_sim.promp import learn

    monkeypatch.setattr(learn, "MIN_ROWS", 0)  # these 24 weights would run in the calling thread
    seen = _threads_seen(monkeypatch, learn)
    demos = _demos()
    old = set_threads(1)
    try:
        a = ProMP(3, n_basis=8).fit(demos, 0.01, max_iter=5, tol=None)
        set_threads(2)
        b = ProMP(3, n_basis=8).fit(demos, 0.01, max_iter=5, tol=None)
    finally:
        set_threads(old)
    for name in ("mu_w_", "Sigma_w_", "noise_var_", "predict_noise_var_"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(seen) == 2  # the two-thread fit did run posteriors on a second thread


def test_the_calibration_with_two_threads_is_bit_identical(monkeypatch):
    """The held-out posteriors' chunks on two threads (`heldout.posteriors`): the calibration's
    choices, its whole record but its timings, and the moments of inference are the plain loop's."""
    from handover_sim.promp import heldout

    seen = _threads_seen(monkeypatch, heldout)
    monkeypatch.setattr(heldout, "MIN_PARALLEL_ROWS", 0)  # these 25-row precisions would run in the calling thread
    demos = _demos()

    def no_times(x):
        if isinstance(x, dict):
            return {k: no_times(v) for k, v in x.items() if k != "seconds"}
        return [no_times(v) for v in x] if isinstance(x, list) else x

    kw = dict(max_iter=5, calibrate_search="climb", calibrate_refit="calibrated")  # fewer candidates, the same code
    old = set_threads(1)
    try:
        a = ProMP(3, n_basis=8).fit(demos, 0.01, **kw)
        assert len(seen) == 1
        set_threads(2)
        b = ProMP(3, n_basis=8).fit(demos, 0.01, **kw)
    finally:
        set_threads(old)
    assert a.calibration_ is not None and no_times(a.calibration_) == no_times(b.calibration_)
    for name in ("predict_noise_var_", "Sigma_w_predict_", "mu_w_predict_", "predict_var_scale_"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(seen) == 2  # the two-thread fit did factorise chunks on a second thread


def test_small_posteriors_stay_in_the_calling_thread(monkeypatch):
    """Below `MIN_ROWS` weights the E-step's items run in the caller's thread, whatever the setting."""
    from handover_sim.promp import learn

    seen = set()
    real = learn.per_item
    monkeypatch.setattr(learn, "per_item", lambda fn, n, parallel=True: real(
        lambda i: (seen.add(threading.get_ident()), fn(i)), n, parallel))
    old = set_threads(2)
    try:
        ProMP(3, n_basis=8).fit(_demos(), 0.01, max_iter=3, tol=None, calibrate=False)
    finally:
        set_threads(old)
    assert seen == {threading.get_ident()}


def test_per_item_runs_every_item_once_and_raises(two_threads):
    seen = np.zeros(50, int)

    def f(i):
        seen[i] += 1
    per_item(f, 50)
    assert np.all(seen == 1)

    def bad(i):
        if i == 7:
            raise ValueError("item 7")
    with pytest.raises(ValueError, match="item 7"):
        per_item(bad, 20)


def test_set_threads_refuses_bad_values():
    for v in (0, -1, 1.5, True, "2"):
        with pytest.raises(InvalidInputError):
            set_threads(v)
    assert get_threads() >= 1
