"""Tests of the demonstration data set (handover_sim.demos)."""

import json
import zipfile

import numpy as np
import pytest

from handover_sim.demos import GENERATOR_VERSION, SCHEMA_VERSION, Demonstration, DemoSet, make_demos
from handover_sim.errors import FileFormatError, InvalidInputError, ShapeError, UnknownNameError
from handover_sim.sim import teacher
from handover_sim.sim.human import HumanMotion
from handover_sim.sim.scene import HandoverScene


@pytest.fixture(scope="module")
def scene():
    return HandoverScene()


@pytest.fixture(scope="module")
def demos(scene):
    return make_demos(4, seed=0, progress=False, scene=scene)


@pytest.fixture(scope="module")
def saved(demos, tmp_path_factory):
    p = tmp_path_factory.mktemp("demos") / "sub" / "demos.npz"
    demos.save(p)
    return p


def test_set_spans_durations_places_and_limits(demos, scene):
    assert len(demos) == 4
    d = np.sort(demos.durations)
    np.testing.assert_allclose(d, [2.0, 3.0, 4.0, 5.0])  # linspace design: the full 2.5x range
    for demo in demos:
        T = int(round(demo.duration / demos.dt)) + 1
        assert demo.trajectory().shape == (T, 10)
        assert 1.2 < demo.path_length < 1.8  # the paper's "about 150 cm"
        q = np.vstack([demo.q, demo.hold_q])
        assert np.all(q >= scene.joint_range[:, 0]) and np.all(q <= scene.joint_range[:, 1])
        assert np.all(demo.joint_speed() <= scene.velocity_limits)
        assert demo.info["final_grasp_error_m"] < 0.005
    cups = np.array([dm.cup_place for dm in demos])
    box = np.asarray(demos.config["box"])
    assert np.all(cups >= box[:, 0]) and np.all(cups <= box[:, 1])
    # Latin hypercube: each of the 4 slices of each axis holds exactly one place
    for ax in range(3):
        cells = np.floor((cups[:, ax] - box[ax, 0]) / (box[ax, 1] - box[ax, 0]) * 4).astype(int)
        assert sorted(cells) == [0, 1, 2, 3]
    tr = demos.trajectories()
    assert len(tr) == 4 and all(t.shape[1] == 10 for t in tr)
    tr[0][0, 0] = 99.0  # a copy: the set is not changed
    assert demos[0].wrist[0, 0] != 99.0


def test_same_seed_same_file_bytes(demos, saved, scene, tmp_path):
    again = make_demos(4, seed=0, progress=False, scene=scene)
    p = again.save(tmp_path / "again.npz")
    assert p.read_bytes() == saved.read_bytes()
    other = make_demos(2, seed=1, progress=False, scene=scene)
    assert not np.allclose(other[0].cup_place, demos[0].cup_place)


def test_roundtrip(demos, saved):
    back = DemoSet.load(saved)
    assert len(back) == len(demos) and back.dt == demos.dt
    assert back.scene_version == demos.scene_version and back.config == demos.config
    for a, b in zip(demos, back):
        for name in ("t", "wrist", "q", "gripper", "hold_q", "hold_gripper", "hold_wrist", "place", "cup_place"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.duration, a.profile, a.seed, a.motion, a.info) == (b.duration, b.profile, b.seed, b.motion, b.info)
        # the stored motion rebuilds the human's wrist path exactly (the episode runner relies on it):
        # bit-equal by construction, since the motion stores its inputs as given and the rebuilt one
        # runs the same computation on them
        np.testing.assert_array_equal(HumanMotion(**b.motion).wrist(b.t), b.wrist)
    assert "4 kept, 0 rejected" in back.summary()
    assert list(saved.parent.iterdir()) == [saved]  # no temporary file left behind


def test_every_kept_demo_passes_physics_playback(saved, scene):
    for demo in DemoSet.load(saved):
        r = teacher.playback(demo, scene)
        assert r.ok, r


def _rewrite(src, dst, *, meta=None, drop=None, replace=None):
    with zipfile.ZipFile(src) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    if meta is not None:
        import io

        m = json.loads(np.load(io.BytesIO(entries["meta.npy"])).tobytes())
        meta(m)
        buf = io.BytesIO()
        np.save(buf, np.frombuffer(json.dumps(m).encode(), dtype=np.uint8))
        entries["meta.npy"] = buf.getvalue()
    if drop:
        del entries[drop]
    if replace:
        import io

        buf = io.BytesIO()
        np.save(buf, replace[1])
        entries[replace[0]] = buf.getvalue()
    with zipfile.ZipFile(dst, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    return dst


def test_corrupt_and_mismatched_files_raise(saved, tmp_path, demos):
    data = saved.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    bad = {
        "trunc": tmp_path / "trunc.npz",
        "junk": tmp_path / "junk.npz",
        "missing": tmp_path / "nope.npz",
        "version": _rewrite(saved, tmp_path / "v.npz", meta=lambda m: m.update(schema_version=SCHEMA_VERSION + 1)),
        "format": _rewrite(saved, tmp_path / "f.npz", meta=lambda m: m.update(format="something else")),
        "array": _rewrite(saved, tmp_path / "a.npz", drop="d001_q.npy"),
        "shape": _rewrite(saved, tmp_path / "s.npz", replace=("d000_q.npy", np.zeros((3, 7)))),
        "nan": _rewrite(saved, tmp_path / "n.npz", replace=("d000_wrist.npy", np.full(demos[0].wrist.shape, np.nan))),
        "count": _rewrite(saved, tmp_path / "c.npz", meta=lambda m: m.update(n=7)),
    }
    for name, path in bad.items():
        with pytest.raises(FileFormatError):
            DemoSet.load(path)
    with pytest.raises(FileFormatError, match="scene version"):
        DemoSet.load(saved, scene_version="sha256:0000")
    DemoSet.load(saved, scene_version=demos.scene_version)  # the right one loads


def test_rejections_are_counted_with_reasons(scene):
    # the near third of this box is out of the arm's reach with a horizontal grasp
    ds = make_demos(3, seed=0, progress=False, scene=scene, box=((0.40, 0.95), (-0.15, 0.15), (1.0, 1.2)))
    assert len(ds) == 3
    assert ds.rejected and all(r["stage"] == "teach" and r["reason"] == "unreachable" for r in ds.rejected)
    assert all(dm.cup_place[0] > 0.5 for dm in ds)
    assert f"{len(ds.rejected)} x teach: unreachable" in ds.summary()


def test_a_process_pool_makes_the_same_set(scene, tmp_path):
    # the box of the test above rejects some candidates: the pool's first round stops at the first
    # rejection and the rest is made one by one, as without a pool
    from handover_sim.experiments.handover.loocv import _executor

    box = ((0.40, 0.95), (-0.15, 0.15), (1.0, 1.2))
    plain = make_demos(3, seed=0, progress=False, scene=scene, box=box)
    with _executor(2) as ex:
        pooled = make_demos(3, seed=0, progress=False, scene=scene, box=box, executor=ex)
    assert plain.rejected and pooled.rejected == plain.rejected
    plain.save(tmp_path / "a.npz")
    pooled.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_bad_arguments(scene, demos):
    with pytest.raises(InvalidInputError):
        make_demos(0, progress=False, scene=scene)
    with pytest.raises(UnknownNameError):
        make_demos(2, profile="zigzag", progress=False, scene=scene)
    with pytest.raises(InvalidInputError):
        make_demos(2, dt=0.02, progress=False, scene=scene)
    d = demos[0]
    with pytest.raises(ShapeError):
        Demonstration(t=d.t, wrist=d.wrist[:, :2], q=d.q, gripper=d.gripper, hold_q=d.hold_q,
                      hold_gripper=d.hold_gripper, hold_wrist=d.hold_wrist, place=d.place,
                      cup_place=d.cup_place, duration=d.duration, profile=d.profile, seed=d.seed)
    with pytest.raises(InvalidInputError):
        DemoSet([d, "x"], scene_version="v")


def test_mixed_profiles(scene):
    ds = make_demos(3, seed=2, progress=False, scene=scene, profile="mixed")
    assert sorted(d.profile for d in ds) == ["fast-slow", "minjerk", "slow-fast"]
    for d in ds:
        assert d.motion["profile"] == d.profile


# --- ensure_demos: a cached set is reused only when what made it matches ----------------------

def _ensure(path, scene, **kw):
    from handover_sim.demos import ensure_demos

    return ensure_demos(path, progress=False, scene=scene, **kw)


def test_ensure_demos_reuses_only_a_matching_set(scene, tmp_path):
    p = tmp_path / "cache" / "demos.npz"
    first = _ensure(p, scene, n=2, seed=0)
    assert first.made and "no demo set" in first.reason
    assert DemoSet.load(p).provenance == {"n": 2, "seed": 0, "generator_version": GENERATOR_VERSION,
                                          "scene_version": teacher.scene_version(scene)}
    stamp = p.stat().st_mtime_ns
    again = _ensure(p, scene, n=2, seed=0)
    assert not again.made and again.reason == "" and p.stat().st_mtime_ns == stamp
    # another seed: says what differs and makes the seed-1 set
    other = _ensure(p, scene, n=2, seed=1)
    assert other.made and "seed 0 (wanted 1)" in other.reason
    assert DemoSet.load(p).provenance["seed"] == 1
    # another n
    more = _ensure(p, scene, n=3, seed=1)
    assert more.made and "n 2 (wanted 3)" in more.reason and len(DemoSet.load(p)) == 3


def test_ensure_demos_remakes_a_set_of_another_generator_or_scene(scene, saved, tmp_path):
    # the 4-demo set of seed 0 with its generator version or scene version changed in the file
    old_gen = tmp_path / "old_gen.npz"
    _rewrite(saved, old_gen, meta=lambda m: m.pop("generator_version"))
    assert DemoSet.load(old_gen).generator_version == 1  # files from before the field existed
    r = _ensure(old_gen, scene, n=4, seed=0)
    assert r.made and f"generator_version 1 (wanted {GENERATOR_VERSION})" in r.reason
    old_scene = tmp_path / "old_scene.npz"
    _rewrite(saved, old_scene, meta=lambda m: m.update(scene_version="sha256:0000000000000000"))
    r = _ensure(old_scene, scene, n=4, seed=0)
    assert r.made and "scene_version 'sha256:0000000000000000'" in r.reason
    assert DemoSet.load(old_scene).provenance == DemoSet.load(saved).provenance
    assert old_scene.read_bytes() == saved.read_bytes()  # the remade set is the same set


@pytest.mark.parametrize("content", [b"not a zip file", "foreign"])
def test_ensure_demos_remakes_a_corrupt_or_foreign_file(scene, tmp_path, content):
    p = tmp_path / "demos.npz"
    if content == "foreign":
        np.savez(p, x=np.arange(3))  # a valid .npz that is not a demo set
    else:
        p.write_bytes(content)
    r = _ensure(p, scene, n=2, seed=0)
    assert r.made and "not a usable demo set" in r.reason
    assert len(DemoSet.load(p)) == 2
    assert sorted(x.name for x in tmp_path.iterdir()) == ["demos.npz"]  # no temporary file left
