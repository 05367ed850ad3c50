"""Randomised trials as data: the rules every sim's ``randomize`` section follows.

A campaign's trial k of a scenario with seed S is a pure function of (scenario, S, k): its
draws come from ``numpy.random.default_rng([S, k])`` in a fixed order (every draw is made
whatever its range, so that widening one range never moves another's draws) and its run
seed is S + k. Every list field of a ``randomize`` section is an interval [low, high] of a
uniform draw (low == high: that value, no randomness). Not for: running trials
(``sims.campaign``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from uvms.errors import ConfigError


def trial_rng(seed: int, k: int) -> np.random.Generator:
    """The generator of trial ``k``'s draws in a campaign of seed ``seed``."""
    return np.random.default_rng([int(seed), int(k)])


def trial_seed(seed: int, k: int) -> int:
    """The run seed (the scenario's random_seed) of trial ``k``."""
    return int(seed) + int(k)


def check_intervals(section, where: str, prefix: str = "randomize") -> None:
    """Raise ConfigError naming ``where`` and the field unless every list field of the
    dataclass ``section`` (nested ones too) is an interval [low, high] with low <= high."""
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        name = f"{prefix}.{f.name}"
        if dataclasses.is_dataclass(value):
            check_intervals(value, where, name)
            continue
        numbers = (
            isinstance(value, list)
            and value
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        )
        if numbers and (len(value) != 2 or not value[0] <= value[1]):
            raise ConfigError(
                f"{where}: field '{name}': {value} is not an interval [low, high] with low <= high"
            )


def uniform(rng: np.random.Generator, interval) -> float:
    """One uniform draw in [low, high] (exactly low when they are equal)."""
    return float(rng.uniform(interval[0], interval[1]))
