"""The kernel's per-row normal generator (SplitMix64 + ziggurat) against scipy.stats."""

import numba as nb
import numpy as np
from scipy import stats

from dpstation.sim.kernel import normal_pair
from dpstation.sim.loop import seed_state


@nb.njit
def _draw(state, n):
    out = np.empty(2 * n)
    for k in range(n):
        state, a, b = normal_pair(state)
        out[2 * k] = a
        out[2 * k + 1] = b
    return out


def test_normals_are_standard_normal():
    x = _draw(seed_state(2026), 200_000)
    assert abs(x.mean()) < 4 / np.sqrt(x.size)
    assert abs(x.var() - 1.0) < 5 * np.sqrt(2 / x.size)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    # the tail beyond the ziggurat's base strip (r = 3.4426) has the right mass
    tail = np.mean(np.abs(x) > 3.442619855899)
    expected = 2 * stats.norm.sf(3.442619855899)
    assert abs(tail - expected) < 5 * np.sqrt(expected / x.size)
    # the two members of a pair are uncorrelated
    assert abs(np.corrcoef(x[::2], x[1::2])[0, 1]) < 4 / np.sqrt(x.size / 2)


def test_streams_are_seeded():
    a = _draw(seed_state(1), 1000)
    assert np.array_equal(a, _draw(seed_state(1), 1000))
    assert not np.array_equal(a, _draw(seed_state(2), 1000))
