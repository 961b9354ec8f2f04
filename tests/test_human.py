"""Tests of the scripted human (handover_sim.sim.human)."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, ShapeError, UnknownNameError
from handover_sim.sim.human import (HANDOVER_BOX, PROFILES, HumanMotion, Occlusion, minimum_jerk,
                                    observe, sample_motion, wrist_place_for_cup)

PLACE = (0.8, 0.0, 1.1)


def test_minimum_jerk_endpoints_and_symmetry():
    z = np.linspace(0, 1, 101)
    s = minimum_jerk(z)
    assert s[0] == 0.0 and s[-1] == 1.0
    np.testing.assert_allclose(s + s[::-1], 1.0, atol=1e-12)  # point symmetric about (1/2, 1/2)
    assert np.all(np.diff(s) >= 0)


@pytest.mark.parametrize("profile", PROFILES)
def test_wrist_starts_ends_and_holds(profile):
    m = HumanMotion(place=PLACE, duration=3.0, profile=profile, bulge=(0, 0.05, 0.1))
    w = m.wrist([-1.0, 0.0, 3.0, 4.0])
    np.testing.assert_allclose(w[0], m.start, atol=1e-12)
    np.testing.assert_allclose(w[1], m.start, atol=1e-12)
    np.testing.assert_allclose(w[2], m.place, atol=1e-12)
    np.testing.assert_allclose(w[3], m.place, atol=1e-12)
    z = m.phase(m.times(0.01))
    assert z[0] == 0 and z[-1] == 1 and np.all(np.diff(z) > -1e-15)


def test_phase_is_linear_for_minjerk_and_warped_otherwise():
    t = np.array([0.0, 1.0, 2.0, 4.0])
    np.testing.assert_allclose(HumanMotion(place=PLACE, duration=4.0).phase(t), t / 4.0)
    # slow-fast: the phase lags behind t / D at mid-time; fast-slow leads (tau + c tau (tau - 1))
    assert HumanMotion(place=PLACE, duration=4.0, profile="slow-fast").phase([2.0])[0] == pytest.approx(0.375)
    assert HumanMotion(place=PLACE, duration=4.0, profile="fast-slow").phase([2.0])[0] == pytest.approx(0.625)


def test_slow_fast_speeds_up():
    m = HumanMotion(place=PLACE, duration=3.0, profile="slow-fast")
    t = m.times(0.001)
    v = np.linalg.norm(np.diff(m.wrist(t), axis=0), axis=1)
    # the speed peaks late (minimum jerk peaks at mid-time) and the first quarter is slower
    assert np.argmax(v) > 0.6 * len(v)
    q = len(v) // 4
    assert v[:q].sum() < 0.6 * v[-q:].sum()
    m2 = HumanMotion(place=PLACE, duration=3.0, profile="fast-slow")
    v2 = np.linalg.norm(np.diff(m2.wrist(t), axis=0), axis=1)
    np.testing.assert_allclose(v2, v[::-1], atol=1e-12)  # time reversal of slow-fast


def test_via_point_is_midpoint_plus_perpendicular_bulge():
    m = HumanMotion(place=PLACE, duration=2.0, bulge=(0.3, 0.0, 0.1))  # x part is along the chord
    chord = m.place - m.start
    assert abs(m.bulge @ chord) < 1e-12
    np.testing.assert_allclose(m.via, (m.start + m.place) / 2 + m.bulge, atol=1e-12)
    assert m.path_length() > np.linalg.norm(chord)


def test_pause_holds_the_wrist_and_keeps_velocity_continuous():
    m = HumanMotion(place=PLACE, duration=3.0, pause_at=0.4, pause_s=1.0)
    assert m.t_end == pytest.approx(4.0)
    t = m.times(0.001)
    w = m.wrist(t)
    np.testing.assert_allclose(w[-1], m.place, atol=1e-12)
    v = np.linalg.norm(np.diff(w, axis=0), axis=1) / 0.001
    t1 = m.tau_to_time(0.4)
    still = (t[1:] > t1 + 0.25) & (t[1:] < t1 + 0.95)  # plateau = pause_s - ramp (0.2 s)
    assert v[still].max() < 1e-9
    assert np.abs(np.diff(v)).max() < 0.01  # no velocity jump at dt = 1 ms


def test_sample_motion_is_seeded_and_in_range():
    a, b = sample_motion(7), sample_motion(np.random.default_rng(7))
    assert a.to_dict() == b.to_dict()
    assert sample_motion(8).to_dict() != a.to_dict()
    box = np.array(HANDOVER_BOX)
    off = np.array([-0.05, 0.0, 0.02])
    for s in range(50):
        m = sample_motion(s, cup_offset=off)
        cup = m.place + off
        assert np.all(cup >= box[:, 0]) and np.all(cup <= box[:, 1])
        assert 2.0 <= m.duration <= 5.0


def test_paths_about_one_and_a_half_metres_and_human_speeds():
    off = (-0.105, 0.0, 0.0)  # the scene's cup grasp point relative to the wrist
    ms = [sample_motion(s, cup_offset=off) for s in range(40)]
    lengths = np.array([m.path_length() for m in ms])
    # the paper: "about 150 cm". The box corners, start jitter and largest bulge bound every path to
    # 1.28-1.75 m (chord 1.28-1.70 m, arc at most 3 % longer); 40 seeded draws average near 1.5 m
    assert lengths.min() > 1.25 and lengths.max() < 1.8
    assert abs(lengths.mean() - 1.5) < 0.05
    fastest = sample_motion(0, duration_range=(2.0, 2.0), cup_offset=off)
    slowest = sample_motion(0, duration_range=(5.0, 5.0), cup_offset=off)
    assert 0.9 < fastest.peak_speed() < 1.6  # a brisk reach
    assert 0.3 < slowest.peak_speed() < 0.7


def test_bad_inputs_raise_named_errors():
    with pytest.raises(ShapeError):
        HumanMotion(place=(1, 2), duration=1.0)
    with pytest.raises(InvalidInputError):
        HumanMotion(place=PLACE, duration=0.0)
    with pytest.raises(InvalidInputError):
        HumanMotion(place=(np.nan, 0, 1), duration=1.0)
    with pytest.raises(UnknownNameError, match="minjerk"):
        HumanMotion(place=PLACE, duration=1.0, profile="fast")
    with pytest.raises(InvalidInputError):
        HumanMotion(place=PLACE, duration=1.0, pause_at=1.5, pause_s=1.0)
    with pytest.raises(InvalidInputError):
        sample_motion(0, duration_range=(3.0, 2.0))
    with pytest.raises(InvalidInputError):
        sample_motion(1.5)
    with pytest.raises(ShapeError):
        observe(np.zeros((5, 2)), 0)


def test_motion_does_not_keep_caller_arrays():
    place = np.array(PLACE)
    m = HumanMotion(place=place, duration=2.0)
    place[0] = 99.0
    assert m.place[0] == 0.8
    with pytest.raises(ValueError):
        m.place[0] = 1.0  # read-only


def test_observe_noise_and_gaps():
    m = HumanMotion(place=PLACE, duration=3.0)
    w = m.wrist(m.times(0.01))
    w0 = w.copy()
    y = observe(w, 3, noise_std=0.001)
    np.testing.assert_array_equal(w, w0)  # never mutates
    np.testing.assert_array_equal(y, observe(w, 3, noise_std=0.001))
    e = (y - w).ravel()
    # 903 samples: the sample std is within 10 % of 1 mm with overwhelming probability (se ~ 2.4 %)
    assert abs(e.std() - 0.001) < 1e-4 and abs(e.mean()) < 2e-4
    g = observe(w, 0, occlusion=[(10, 40), (100, 101)])
    nan_rows = np.isnan(g).all(axis=1)
    assert nan_rows.sum() == 31 and nan_rows[10:40].all() and nan_rows[100]
    assert not np.isnan(g[~nan_rows]).any()
    r = observe(w, 0, occlusion=Occlusion(n_gaps=2, min_len=20, max_len=20))
    k = np.isnan(r).all(axis=1).sum()
    assert 20 <= k <= 40
    with pytest.raises(InvalidInputError):
        observe(w, 0, occlusion=[(5, 1000)])


def test_wrist_place_for_cup():
    np.testing.assert_allclose(wrist_place_for_cup((0.7, 0, 1.1), (-0.1, 0, 0.05)), (0.8, 0, 1.05))
