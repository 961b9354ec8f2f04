import pytest

from handover_sim import errors


def test_every_error_derives_from_base():
    for name in errors.__all__:
        assert issubclass(getattr(errors, name), errors.HandoverSimError)


def test_unknown_name_lists_valid_names():
    err = errors.UnknownNameError("camera", "top", ["side", "overview"])
    assert str(err) == "unknown camera 'top'; valid names: overview, side"
    with pytest.raises(KeyError):
        raise err


def test_a_negative_seed_is_a_named_error_at_every_boundary():
    # numpy's generators take seeds >= 0; a negative one used to reach numpy's own ValueError deep
    # inside (handover-sim demos/run/letters printed its traceback, a sweep recorded failed tasks)
    import numpy as np

    from handover_sim._rng import check_random_state, derive_seed
    from handover_sim.demos import make_demos
    from handover_sim.experiments.handover import LoocvConfig
    from handover_sim.experiments.letters.common import as_rng, seeds
    from handover_sim.experiments.sweep import SweepConfig
    from handover_sim.promp.gaussian import as_rng as promp_rng

    for call in (lambda: check_random_state(-1), lambda: check_random_state(np.int64(-5)),
                 lambda: derive_seed(-1), lambda: derive_seed(0, 3, -2), lambda: as_rng(-1), lambda: seeds(-1, 3),
                 lambda: promp_rng(-1), lambda: make_demos(n=2, seed=-1, progress=False),
                 lambda: LoocvConfig(seed=-1), lambda: SweepConfig(seeds=(0, -3))):
        with pytest.raises(errors.InvalidInputError, match=">= 0"):
            call()
    assert check_random_state(0).integers(10) == np.random.default_rng(0).integers(10)  # 0 stays a seed
    with pytest.raises(errors.InvalidInputError):
        LoocvConfig(seed=1.5)


@pytest.mark.parametrize("argv, message", [
    (["letters", "--seed", "-3"], "argument --seed: expected an integer >= 0 (a seed), got -3"),
    (["demos", "--seed", "x"], "argument --seed: expected an integer >= 0 (a seed), got 'x'"),
    (["sweep", "--seeds", "1", "-2"], "argument --seeds: expected an integer >= 0 (a seed), got -2"),
    (["run", "--workers", "0"], "argument --workers: expected an integer >= 1 (processes), got 0"),
])
def test_the_cli_refuses_negative_seeds_and_no_workers(argv, message, capsys):
    from handover_sim.cli import build_parser

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
