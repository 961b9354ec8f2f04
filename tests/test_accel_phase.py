"""The accelerating phase z = a t + b t^2 (eq. 11 with phi = (1, 2 t)) and ProMP.online_phase."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, PhaseModelError, ShapeError
from handover_sim.promp import AcceleratingPhase, LinearPhase, ProMP

from synthetic_demos import DT, shape, three_dof_demos

NOISE = 0.01


@pytest.fixture(scope="module")
def model():
    return ProMP(3, n_basis=12).fit(three_dof_demos(NOISE), DT, max_iter=30)


def test_without_acceleration_it_is_the_linear_phase():
    a = np.array([[0.5, 0.0], [0.3, 0.0]])
    ph = AcceleratingPhase(t_max=10.0)
    np.testing.assert_allclose(ph.z(a, 400, DT), LinearPhase().z(a[:, :1], 400, DT), atol=1e-12)
    np.testing.assert_allclose(ph.durations(a, DT), [2.0, 1 / 0.3])


def test_a_slowing_phase_stands_still_at_its_top_and_never_runs_back():
    ph = AcceleratingPhase(t_max=10.0)
    a = np.array([[0.6, -0.1], [0.6, -0.05], [0.2, 0.1]])  # top at z 0.9; reaches 1; speeds up
    Z = ph.z(a, 800, DT)
    assert np.all(np.diff(Z, axis=1) >= 0)
    assert Z[0].max() == pytest.approx(0.9) and Z[0, -1] == pytest.approx(0.9)
    d = ph.durations(a, DT)
    assert d[0] == pytest.approx(3.0)  # stands still from its top on
    for i in (1, 2):  # the time the phase reaches 1
        assert a[i, 0] * d[i] + a[i, 1] * d[i] ** 2 == pytest.approx(1.0)


def test_the_likelihood_picks_the_acceleration_of_a_movement_that_slows_down(model):
    # z = a t + b t^2 with a = 0.75, b = -0.09: the speed falls from 0.75 to 0.3 /s over 2.5 s
    a_true, b_true = 0.75, -0.09
    t = np.arange(0, 1.6, DT)
    z_true = a_true * t + b_true * t * t
    g = np.random.default_rng(3)
    Y = shape(z_true, np.ones(3)) + NOISE * g.standard_normal((t.size, 3))
    bs = np.linspace(-0.2, 0.1, 31)
    alphas = np.column_stack([np.full(bs.size, a_true), bs])
    on = model.online_phase(AcceleratingPhase(t_max=model.max_duration_), alphas, dims=[0, 1, 2], dt=DT)
    for y in Y:
        on.update(y)
    b_hat = float(on.weights @ bs)
    # the grid's spacing is 0.01; the rows pin b to within a few of them
    assert abs(b_hat - b_true) <= 0.03, b_hat
    # a linear phase through the true phase now explains the same rows worse
    lin = model.online(dims=[0, 1, 2], alpha=np.array([z_true[-1] / t[-1]]), dt=DT, observed=Y)
    assert on.log_evidence > lin.log_evidence


@pytest.mark.parametrize("bad, err", [(np.ones((3, 1)), ShapeError), (np.ones(3), ShapeError),
                                      (np.array([[0.5, np.nan]]), PhaseModelError)])
def test_bad_samples_are_named_errors(model, bad, err):
    with pytest.raises(err):
        model.online_phase(AcceleratingPhase(t_max=5.0), bad, dims=[0, 1, 2])


def test_bad_t_max_and_importance_weights_are_named_errors(model):
    with pytest.raises(InvalidInputError):
        AcceleratingPhase(t_max=0.0)
    with pytest.raises(ShapeError):
        model.online_phase(AcceleratingPhase(t_max=5.0), np.ones((2, 2)), log_iw=np.zeros(3))
