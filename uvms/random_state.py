"""Random draws as a function of (seed, tick): no generator kept between events.

A stochastic system draws the noise of its k-th periodic event from
``numpy.random.default_rng([seed, k])``, a pure function of its seed and the event's
index, so every new context, every re-initialised simulation and every process gives
the same draws for the same seed, and the update stays an ordinary discrete update (no
generator in the context to copy). See docs/decisions.md, D-16.

``tick_generator`` gives default_rng's generator, in the same state, without its cost:
numpy's SeedSequence hash (``numpy/random/bit_generator.pyx``) in a compiled kernel and
PCG64's seeding (``pcg64_set_seed``) on Python integers, set into a generator kept per
thread and stream (about 10 us instead of 20 to 30 us a draw). A stream's generator is
valid until that stream's next call.
"""

import threading

import numba
import numpy as np

# Stream tags: each stochastic system keys its draws [seed, tag, k], so that no two systems
# of one run draw the same numbers.
NAVIGATION, THRUSTER_MONITOR, CURRENT, CURRENT_INFORMATION = 1, 2, 3, 4

_M32 = 0xFFFFFFFF
_PCG_MULT = 0x2360ED051FC65DA44385DF649FCCF645  # PCG_DEFAULT_MULTIPLIER_128
_M128 = (1 << 128) - 1


def tick_index(t: float, period: float) -> int:
    """The index k of the periodic event at time t (s) of period ``period`` (s)."""
    return int(round(t / period))


@numba.njit(cache=True)
def _seed_words(entropy):
    """SeedSequence(entropy).generate_state(8, uint32) for uint32 words ``entropy``
    (numpy's pool of 4 words, its hashmix and mix constants)."""
    m = np.uint64(0xFFFFFFFF)
    h = np.uint64(0x43B0D7E5)
    pool = np.zeros(4, np.uint64)
    for i in range(4):
        v = entropy[i] if i < entropy.shape[0] else np.uint64(0)
        v = (v ^ h) & m
        h = (h * np.uint64(0x931E8875)) & m
        v = (v * h) & m
        pool[i] = v ^ (v >> np.uint64(16))
    for s in range(4 + max(0, entropy.shape[0] - 4)):
        for d in range(4):
            if s < 4 and s == d:
                continue
            v = pool[s] if s < 4 else entropy[s]
            v = (v ^ h) & m
            h = (h * np.uint64(0x931E8875)) & m
            v = (v * h) & m
            v = v ^ (v >> np.uint64(16))
            r = (np.uint64(0xCA01F9DD) * pool[d] - np.uint64(0x4973F715) * v) & m
            pool[d] = r ^ (r >> np.uint64(16))
    out = np.zeros(8, np.uint64)
    hb = np.uint64(0x8B51F9DD)
    for i in range(8):
        v = (pool[i % 4] ^ hb) & m
        hb = (hb * np.uint64(0x58F38DED)) & m
        v = (v * hb) & m
        out[i] = v ^ (v >> np.uint64(16))
    return out


def _entropy_words(entropy) -> np.ndarray:
    """The uint32 words numpy's SeedSequence makes of a sequence of non-negative ints."""
    out = []
    for x in entropy:
        x = int(x)
        if x < 0:
            raise ValueError(f"seed words must be non-negative, got {x}")
        out.append(x & _M32)
        x >>= 32
        while x:
            out.append(x & _M32)
            x >>= 32
    return np.array(out, np.uint64)


def pcg64_state(entropy) -> tuple[int, int]:
    """PCG64's (state, inc) as ``default_rng(entropy)`` seeds it."""
    w = _seed_words(_entropy_words(entropy)).tolist()
    u = [w[2 * i] | (w[2 * i + 1] << 32) for i in range(4)]
    init_state, init_seq = (u[0] << 64) | u[1], (u[2] << 64) | u[3]
    inc = ((init_seq << 1) | 1) & _M128
    state = (((inc + init_state) & _M128) * _PCG_MULT + inc) & _M128
    return state, inc


_local = threading.local()


def tick_generator(seed, t: float, period: float) -> np.random.Generator:
    """The generator of the periodic event at time t (s): default_rng([*seed, k])'s, in
    its state (seed, the stream: an int or a sequence of non-negative ints). Valid until
    the same stream's next call in this thread."""
    s = tuple(seed) if isinstance(seed, (list, tuple, np.ndarray)) else (seed,)
    state, inc = pcg64_state([*s, tick_index(t, period)])
    kept = getattr(_local, "generators", None)
    if kept is None:
        kept = _local.generators = {}
    g = kept.get(s)
    if g is None:
        if len(kept) >= 64:  # a worker's earlier runs' streams
            kept.clear()
        g = kept[s] = np.random.Generator(np.random.PCG64(0))
    g.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": state, "inc": inc},
        "has_uint32": 0,
        "uinteger": 0,
    }
    return g


_seed_words(np.zeros(1, np.uint64))  # compiled (or read from numba's cache) at import
