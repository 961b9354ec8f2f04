"""PhaseTracker: the paper's online estimation as a special case, pauses, speed changes, errors."""

import copy

import numpy as np
import pytest

from handover_sim.errors import (
    HandoverSimError, InvalidInputError, NotFittedError, PhaseModelError, ShapeError)
from handover_sim.promp import MultiPhase, ProMP
from handover_sim.promp.track import PhaseTracker

from synthetic_demos import DT, shape, three_dof_demos

NOISE = 0.01


@pytest.fixture(scope="module")
def data():
    demos = three_dof_demos(NOISE)
    return demos, ProMP(3, n_basis=12).fit(demos, DT, max_iter=30)


def movement(z_true, seed=1):
    g = np.random.default_rng(seed)
    return shape(z_true, 1 + 0.1 * g.standard_normal(3)) + NOISE * g.standard_normal((len(z_true), 3))


def run(tracker, Y):
    return [tracker.update(y, DT) for y in Y]


def test_equals_online_predictor_without_motion_noise(data):
    demos, m = data
    Y = demos[4]
    op = m.online(n_samples=30, rng=5, sampling="prior")  # the tracker's particles: prior draws
    tr = PhaseTracker(m, n_particles=30, process_noise=0, stop_rate=0, resample_below=0, rng=5)
    for k in range(40):
        op.update(Y[k])
        s = tr.update(Y[k], DT)
    np.testing.assert_allclose(tr.weights, op.weights, atol=1e-10)
    pr = op.predict(horizon=100)
    tp = tr.predict(steps=np.arange(61))  # rows 39..99 from the start
    np.testing.assert_allclose(tp.mean, pr.mean[39:100], atol=1e-9)
    np.testing.assert_allclose(tp.var, pr.var[39:100], atol=1e-9)
    assert np.all(m.predict_var_scale_ != 1.0)  # both apply the calibrated band factor
    assert abs(s.log_evidence - pr.log_evidence) < 1e-8 * abs(pr.log_evidence)  # chain rule, eq. (20)
    np.testing.assert_allclose(tp.z_mean[0], op.weights @ pr.phase_samples[:, 0] * 39 * DT, atol=1e-12)


def test_multiphase_equals_online_predictor(data):
    demos, _ = data
    m = ProMP(3, n_basis=10, phase=MultiPhase(2, 3.0)).fit(demos, DT, max_iter=3, rng=0)
    Y = demos[2]
    op = m.online(n_samples=20, rng=2, sampling="prior")
    tr = PhaseTracker(m, n_particles=20, process_noise=0, stop_rate=0, resample_below=0, rng=2)
    for k in range(50):
        op.update(Y[k])
        tr.update(Y[k], DT)
    np.testing.assert_allclose(tr.weights, op.weights, atol=1e-10)
    pr = op.predict(horizon=120, out_dims=[1])
    tp = tr.predict(steps=np.arange(71), out_dims=[1])
    np.testing.assert_allclose(tp.mean[:, 1], pr.mean[49:120, 1], atol=1e-9)
    mean_a, cov_a = tr.alpha_posterior()
    np.testing.assert_allclose(mean_a, op.weights @ op.phase_samples, atol=1e-10)
    assert cov_a.shape == (2, 2) and np.all(np.linalg.eigvalsh(cov_a) >= -1e-15)
    assert np.isnan(tp.mean[:, 0]).all()
    tr = PhaseTracker(m, n_particles=32, rng=0)  # with motion noise and stops: finite, advancing
    st = [tr.update(y, DT) for y in Y[:60]]
    assert all(np.isfinite([s.z_mean, s.z_sd, s.zdot_mean, s.log_evidence]).all() for s in st)
    assert 0 < st[-1].z_mean < 1 and np.all(np.diff([s.z_mean for s in st]) > -0.05)


# Tolerances below are in phase units: 0.05 is 5 % of the movement (about 5 cm of a 1 m reach). The
# linear-phase online predictor misses each of these checks by far (asserted too), so they can fail.
Z_TOL = 0.05




def _pause_profile(alpha=0.5, pause_at=0.5, pause_s=1.0):
    t_move = 1.0 / alpha
    n1 = int(round(pause_at * t_move / DT))
    n_p = int(round(pause_s / DT))
    z1 = np.arange(n1) * DT * alpha
    z2 = np.full(n_p, n1 * DT * alpha)
    n3 = int(round((1 - n1 * DT * alpha) / (alpha * DT))) + 1
    z3 = np.minimum(n1 * DT * alpha + np.arange(n3) * DT * alpha, 1.0)
    return np.concatenate([z1, z2, z3]), n1, n_p


def test_pause_phase_stops_and_resumes(data):
    _, m = data
    z_true, n1, n_p = _pause_profile()
    Y = movement(z_true)
    st = run(PhaseTracker(m, n_particles=64, rng=0), Y)
    z = np.array([s.z_mean for s in st])
    zd = np.array([s.zdot_mean for s in st])
    assert all(np.isfinite([s.z_mean, s.z_sd, s.zdot_mean]).all() for s in st)
    pause = slice(n1 + n_p // 2, n1 + n_p)  # the second half of the pause
    assert np.max(np.abs(z[pause] - z_true[pause])) < Z_TOL  # the estimate stays
    assert np.max(zd[pause]) < 0.2 * 0.5  # zdot near 0 (below a fifth of the true speed)
    assert max(s.p_stopped for s in st[pause]) > 0.5
    after = slice(n1 + n_p + 25, len(z_true))  # 0.5 s after resuming: moving again
    assert np.max(np.abs(z[after] - z_true[after])) < Z_TOL
    assert np.min(zd[after][:-5]) > 0.5 * 0.5
    # the paper's linear-phase estimate cannot stop: at the end of the pause it is far ahead
    op = m.online(n_samples=32, rng=0)
    for y in Y[:n1 + n_p]:
        op.update(y)
    pr = op.predict(horizon=n1 + n_p)
    assert abs(pr.z_mean[-1] - z_true[n1 + n_p - 1]) > Z_TOL


def test_speed_change(data):
    _, m = data
    a1, a2 = 0.5, 0.5 / 1.75  # second half 1.75 x slower
    n1 = int(round(0.5 / a1 / DT))
    z1 = np.arange(n1) * DT * a1
    n2 = int(round(0.5 / a2 / DT)) + 1
    z_true = np.minimum(np.concatenate([z1, n1 * DT * a1 + np.arange(n2) * DT * a2]), 1.0)
    Y = movement(z_true, seed=2)
    st = run(PhaseTracker(m, n_particles=64, rng=0), Y)
    z = np.array([s.z_mean for s in st])
    late = slice(n1 + 50, len(z_true) - 5)  # from 1 s after the change
    err_tr = np.max(np.abs(z[late] - z_true[late]))
    assert err_tr < Z_TOL
    zd = np.array([s.zdot_mean for s in st])
    assert abs(np.median(zd[late]) - a2) < 0.25 * a2
    op = m.online(n_samples=32, rng=0)
    for y in Y[:late.stop]:
        op.update(y)
    pr = op.predict(horizon=late.stop)
    # a constant rate cannot follow the change: the one-rate predictor's phase error exceeds the
    # tracker's (its calibrated noise keeps it near Z_TOL, so the bound is relative)
    assert np.max(np.abs(pr.z_mean[late] - z_true[late])) > 2 * err_tr


def test_determinism_by_seed(data):
    demos, m = data
    Y = demos[1]
    a = run(PhaseTracker(m, n_particles=16, rng=3), Y)
    b = run(PhaseTracker(m, n_particles=16, rng=3), Y)
    c = run(PhaseTracker(m, n_particles=16, rng=4), Y)
    assert [s.z_mean for s in a] == [s.z_mean for s in b]
    assert [s.z_mean for s in a] != [s.z_mean for s in c]
    tr = PhaseTracker(m, n_particles=16, rng=3)
    run(tr, Y)
    tr.reset()
    assert [s.z_mean for s in run(tr, Y)] == [s.z_mean for s in a]


def test_outlier_rows_are_reported_and_not_absorbed(data):
    demos, m = data
    Y = demos[0]
    tr = PhaseTracker(m, n_particles=16, rng=0, gate_prob=0.0)
    ref = PhaseTracker(m, n_particles=16, rng=0, gate_prob=0.0)
    for k in range(20):
        tr.update(Y[k], DT)
        ref.update(Y[k], DT)
    s = tr.update(np.array([1e200, 0.0, 0.0]), DT)  # every particle at -inf log-likelihood
    assert s.outlier and np.isnan(s.log_lik_row)
    assert np.isfinite([s.z_mean, s.z_sd, s.zdot_mean, s.ess, s.log_evidence]).all()
    p = tr.predict(steps=5)
    assert np.isfinite(p.mean).all() and np.isfinite(p.var).all()
    s = PhaseTracker(m, n_particles=16, rng=0, gate_prob=1e-9).update(np.array([50.0, 50.0, 50.0]), DT)
    assert s.outlier  # 5000 sd off: outside the optional gate for every particle
    assert not PhaseTracker(m, n_particles=16, rng=0).update(np.array([50.0, 50.0, 50.0]), DT).outlier
    s2 = tr.update(Y[21], DT)
    assert not s2.outlier and np.isfinite(s2.log_lik_row)


def test_bad_input(data):
    _, m = data
    with pytest.raises(InvalidInputError):
        PhaseTracker(m, n_particles=1)
    with pytest.raises(InvalidInputError):
        PhaseTracker(m, process_noise=-0.1)
    with pytest.raises(InvalidInputError):
        PhaseTracker(m, dims=[0, 5])
    bad = copy.deepcopy(m)
    bad.mu_alpha_ = np.array([np.nan])
    with pytest.raises(PhaseModelError):
        PhaseTracker(bad)
    with pytest.raises(NotFittedError):
        PhaseTracker(ProMP(3))
    tr = PhaseTracker(m, dims=[0, 2], n_particles=4)
    with pytest.raises(ShapeError):
        tr.update([0.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError):
        tr.update([np.inf, 0.0])
    with pytest.raises(InvalidInputError):
        tr.update([0.0, 0.0], dt=0.0)
    with pytest.raises(InvalidInputError):
        tr.predict(steps=-1)
    s = tr.update([np.nan, 0.1])  # a partly occluded row is fine
    assert np.isfinite(s.z_mean) and issubclass(PhaseModelError, HandoverSimError)


def test_a_proposal_equal_to_the_prior_changes_nothing(data):
    demos, m = data
    a = PhaseTracker(m, n_particles=16, rng=3)
    b = PhaseTracker(m, n_particles=16, rng=3)
    b.reset(3, proposal=(m.mu_alpha_, m.Sigma_alpha_))  # p(alpha) / q(alpha) = 1
    for y in demos[1][:40]:
        sa, sb = a.update(y, DT), b.update(y, DT)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert sa.log_evidence == sb.log_evidence and sa.z_mean == sb.z_mean


def test_a_proposal_tracks_a_movement_faster_than_any_learned(data):
    _, m = data
    alpha_fast = 1.3 / 1.6  # 30 % faster than the fastest training demo (1.6-2.4 s)
    n = int(round(1.0 / (alpha_fast * DT))) + 1
    z_true = np.minimum(np.arange(n) * DT * alpha_fast, 1.0)
    Y = movement(z_true, seed=4)
    k0 = n // 3  # a third observed: the posterior of these rows is near the true speed
    # a proposal around the phase posterior of the first rows (as the policy makes it)
    pred = m.predict(Y[:k0], DT, n_samples=20, rng=0, refine=4)
    err = {}
    for name, prop in (("prior", None), ("proposal", m.proposal_from(pred))):
        tr = PhaseTracker(m, n_particles=32, process_noise=0.0, stop_rate=0.0, rng=0)
        tr.reset(0, proposal=prop)
        st = run(tr, Y)
        z = np.array([s.z_mean for s in st])
        err[name] = float(np.max(np.abs(z[k0:] - z_true[k0:])))
        assert np.isfinite(st[-1].log_evidence)
    # none of 32 prior particles is as fast: the prior's estimate lags by more than Z_TOL at some
    # point (asserted, so the check below can fail); the proposal's stays within it
    assert err["prior"] > Z_TOL
    assert err["proposal"] < Z_TOL


def test_a_bad_proposal_is_a_named_error(data):
    _, m = data
    tr = PhaseTracker(m, n_particles=4, rng=0)
    with pytest.raises(PhaseModelError, match="proposal"):
        tr.reset(proposal=(np.array([np.nan]), np.eye(1)))
    with pytest.raises(PhaseModelError, match="positive definite"):
        tr.reset(proposal=(np.array([0.5]), np.zeros((1, 1))))
    with pytest.raises(ShapeError):
        tr.reset(proposal=(np.array([0.5, 0.5]), np.eye(2)))
