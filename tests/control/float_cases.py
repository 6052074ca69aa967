"""Floats for bit-for-bit tests of the compiled and scalar forms against numpy (test helpers)."""
import math
import random


def bits(v: float) -> tuple:
    """A float and its sign: -0.0 and 0.0 compare equal, their signs do not."""
    return (float(v), math.copysign(1.0, float(v)))


def random_value(rng: random.Random) -> float:
    """A signed zero (5 %) or a value of magnitude 0.5e-6 to 2e5, log-uniform."""
    kind = rng.random()
    if kind < 0.05:
        return rng.choice((0.0, -0.0))
    return rng.choice((-1.0, 1.0)) * rng.uniform(0.5, 2.0) * 10.0 ** rng.uniform(-6, 5)
