from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tomd_datasets.dataset._splits import _counts, assign_by_sequence, assign_random


@pytest.mark.parametrize(
    ("n", "want"), [(10, [8, 1, 1]), (90, [72, 9, 9]), (3508, [2806, 351, 351]), (25, [20, 3, 2])]
)
def test_counts_are_8_1_1_within_rounding(n, want):
    assert _counts(n, (8, 1, 1)) == want
    got = np.bincount(assign_random(n, (8, 1, 1), seed=0), minlength=3)
    assert got.tolist() == want


@given(st.integers(0, 5000), st.integers(0, 2**31))
def test_random_split_is_a_seeded_partition(n, seed):
    a = assign_random(n, (8, 1, 1), seed)
    assert len(a) == n
    assert np.array_equal(a, assign_random(n, (8, 1, 1), seed))
    counts = np.bincount(a, minlength=3)
    exact = np.array([0.8, 0.1, 0.1]) * n
    assert np.all(np.abs(counts - exact) < 1.0)


def test_random_split_depends_on_seed():
    assert not np.array_equal(assign_random(100, (8, 1, 1), 0), assign_random(100, (8, 1, 1), 1))


def test_by_sequence_uses_whole_sequences_and_fills_every_split():
    sizes = {"a": 3000, "b": 170, "c": 170, "d": 168}
    got = assign_by_sequence(sizes, (8, 1, 1), seed=0)
    assert got is not None
    assert set(got.values()) == {0, 1, 2}
    assert got["a"] == 0  # the big sequence is the training set
    assert assign_by_sequence(sizes, (8, 1, 1), seed=0) == got
    many = {f"s{i}": 100 + i for i in range(14)}  # greedy path
    g2 = assign_by_sequence(many, (8, 1, 1), seed=3)
    assert g2 is not None
    assert set(g2.values()) == {0, 1, 2}
    assert set(g2) == set(many)


def test_by_sequence_needs_three_sequences():
    assert assign_by_sequence({"a": 10, "b": 10, "c": 0}, (8, 1, 1), 0) is None
