"""Randomness: one coercion of an ``rng`` argument and named, derived seed streams.

Every function that draws random numbers takes one ``rng`` argument (an int seed or a
``numpy.random.Generator``) and turns it into a Generator with :func:`check_random_state`; there is
no global random state. Independent streams of one experiment seed (a fold's recording noise, its
policy, its episode) are derived with :func:`derive_seed`, so that adding a stream never shifts the
numbers of another.
"""

from __future__ import annotations

import numpy as np

from handover_sim.errors import InvalidInputError

__all__ = ["check_random_state", "derive_seed"]


def check_random_state(rng: int | np.integer | np.random.Generator | None) -> np.random.Generator:
    """A Generator from an int seed or a Generator (returned as is, so its draws continue).

    Parameters
    ----------
    rng : int, numpy integer, Generator or None
        None draws a fresh seed from the operating system (not reproducible; library code passes
        seeds).

    Raises
    ------
    InvalidInputError
        For a negative seed (numpy's generators take seeds >= 0) and anything else (a float, a
        bool, a legacy ``RandomState``).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        if rng is not None and rng < 0:
            raise InvalidInputError(f"rng seed must be an int >= 0, got {int(rng)}")
        return np.random.default_rng(rng)
    raise InvalidInputError(f"rng must be an int seed or a numpy.random.Generator, got {type(rng).__name__}")


def derive_seed(seed: int, *stream: int) -> int:
    """A 32-bit seed for the stream ``stream`` (a path of ints) of the experiment seed ``seed``.

    ``derive_seed(s, a, b)`` is ``SeedSequence([s, a, b]).generate_state(1)[0]``: distinct paths give
    independent streams. Every entry must be an int >= 0 (InvalidInputError otherwise).
    """
    if any(int(v) < 0 for v in (seed, *stream)):
        raise InvalidInputError(f"seeds must be ints >= 0, got the stream {[int(seed), *(int(v) for v in stream)]}")
    return int(np.random.SeedSequence([int(seed), *(int(s) for s in stream)]).generate_state(1)[0])
