"""The MultiPhase time basis' placement (``span``, ``width``, ``MultiPhase.for_durations``)."""

from __future__ import annotations

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError
from handover_sim.promp import MultiPhase, ProMP
from handover_sim.promp.basis import GaussianBasis
from handover_sim.promp.phase import FWHM_WIDTH, phase_from_dict


def test_span_defaults_to_t_max_and_scales_the_basis():
    t = np.linspace(0, 3, 31)
    a, b = MultiPhase(3, 3.0), MultiPhase(3, 3.0, span=3.0)
    assert np.array_equal(a.phi(t), b.phi(t))
    c = MultiPhase(3, 3.0, width=0.2, span=1.5)
    assert np.allclose(c.phi(t), GaussianBasis(3, width=0.2)(t / 1.5), atol=0, rtol=1e-15)
    # the integrated phase follows the basis: z reaches 1 near t = 1 s, before the last centre
    # (1.5 s), so a slow start delays it and a slow end (after 1 s) hardly does
    slow_start, slow_end = c.durations([[0.5, 1.0, 1.0]], 0.01)[0], c.durations([[1.0, 1.0, 0.5]], 0.01)[0]
    assert slow_start > 1.1 > slow_end > 0.99


def test_fwhm_width_is_half_maximum_at_half_spacing():
    # exp(-(1/2)^2 / (2 h^2)) = 1/2 for h = FWHM_WIDTH: the Gaussian is at half height half a spacing away
    assert np.exp(-0.25 / (2 * FWHM_WIDTH ** 2)) == pytest.approx(0.5, rel=1e-12)


def test_for_durations_places_the_centres_on_the_mean_movement():
    d = [1.0, 2.0, 3.0]
    ph = MultiPhase.for_durations(3, d)
    assert ph.t_max == 6.0 and ph.span == 2.0 and ph.width == pytest.approx(FWHM_WIDTH / 2)
    phi = ph.phi(np.array([0.0, 1.0, 2.0]))
    assert np.all(np.argmax(phi, axis=1) == [0, 1, 2])  # each function dominates at its centre
    assert MultiPhase.for_durations(2, d, t_max=4.0, width=0.3).t_max == 4.0
    assert MultiPhase.for_durations(2, d, t_max_factor=1.5).t_max == 4.5


@pytest.mark.parametrize("make", [
    lambda: MultiPhase(2, 2.0, span=0.0),
    lambda: MultiPhase(2, 2.0, span=float("nan")),
    lambda: MultiPhase(2, 2.0, span=True),
    lambda: MultiPhase(2, 2.0, width=-1.0),
    lambda: MultiPhase.for_durations(2, []),
    lambda: MultiPhase.for_durations(2, [1.0, -1.0]),
    lambda: MultiPhase.for_durations(1, [1.0]),
    lambda: MultiPhase.for_durations(2, [1.0], t_max_factor=0.5),
])
def test_bad_basis_raises_a_named_error(make):
    with pytest.raises(InvalidInputError):
        make()


def test_span_survives_dict_and_file_round_trips(tmp_path):
    ph = MultiPhase(2, 3.0, width=0.4, span=1.2)
    q = phase_from_dict(ph.to_dict())
    assert (q.t_max, q.width, q.span) == (3.0, 0.4, 1.2)
    old = phase_from_dict({"kind": "multi", "n_params": 2, "t_max": 3.0, "width": None})  # before span
    assert old.span is None
    rng = np.random.default_rng(0)
    demos = []
    for _ in range(4):
        T = rng.uniform(1.0, 1.4)
        z = np.arange(0, T + 1e-9, 0.02) / T
        demos.append(np.column_stack([np.sin(np.pi * z), z]) + 1e-3 * rng.standard_normal((len(z), 2)))
    m = ProMP(2, n_basis=6, phase=ph, n_phase_samples=8).fit(demos, 0.02, max_iter=3, rng=0, calibrate=False)
    m.save(tmp_path / "m.npz")
    m2 = ProMP.load(tmp_path / "m.npz")
    assert m2.phase_.span == 1.2 and m2.phase_.width == 0.4
    obs = demos[0][:20]
    p, p2 = m.predict(obs, 0.02, n_samples=10, rng=1), m2.predict(obs, 0.02, n_samples=10, rng=1)
    assert np.allclose(p.mean, p2.mean, atol=1e-12)


def test_letters_iv_c_config_validates_the_basis_options():
    from handover_sim.errors import UnknownNameError
    from handover_sim.experiments.letters import PhaseParamsConfig

    assert PhaseParamsConfig(phase_basis="durations", phase_width=0.3).phase_basis == "durations"
    with pytest.raises(UnknownNameError) as e:
        PhaseParamsConfig(phase_basis="mean")
    assert "durations" in str(e.value)
    with pytest.raises(InvalidInputError):
        PhaseParamsConfig(phase_width=-0.1)
