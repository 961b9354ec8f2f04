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
