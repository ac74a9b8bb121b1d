"""The numpy-1.26 AVX-512 argsort re-implementation: a valid sort, deterministic ties."""

from __future__ import annotations

import numpy as np
import pytest

from pwkit.data._avx512_argsort import numpy1_avx512_argsort


@pytest.mark.parametrize("n", [0, 1, 2, 7, 8, 9, 16, 17, 33, 64, 65, 257, 300, 1000, 2500])
@pytest.mark.parametrize("high", [3, 2**63])
def test_is_a_sort_permutation(n, high):
    k = np.random.default_rng(n).integers(0, high, n).astype(np.uint64)
    a = numpy1_avx512_argsort(k)
    assert sorted(a.tolist()) == list(range(n))
    assert np.all(k[a][1:] >= k[a][:-1])


def test_ties_are_not_stable_but_deterministic():
    k = np.repeat(np.arange(50, dtype=np.uint64), 40)[np.random.default_rng(0).permutation(2000)]
    a, b = numpy1_avx512_argsort(k), numpy1_avx512_argsort(k.copy())
    assert np.array_equal(a, b)
    assert not np.array_equal(a, np.argsort(k, kind="stable"))
