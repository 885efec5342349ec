"""The fault detection's sort-free medians against a plain sort (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from redimu_gcs.estimation.fdi.consensus import median_of_three_others
from redimu_gcs.estimation.fdi.sliding_median import SlidingDiffMedians

_VALUE = st.one_of(st.floats(-5, 5, allow_nan=False), st.sampled_from([0.0, -0.0, 1.0, np.nan]))
_STEP = st.tuples(st.lists(_VALUE, min_size=6, max_size=6), st.lists(_VALUE, min_size=6,
                  max_size=6), st.booleans(), st.booleans(), st.booleans())


def _reference(window: list, groups: int, axes: int):
    """Median by sorting (NaN last), as fdi.py computed it before: inf with no value."""
    out = np.full((groups, axes), np.inf)
    counts = np.zeros(groups, int)
    for g in range(groups):
        rows = [entry[g] for entry in window if entry is not None and entry[g] is not None]
        counts[g] = len(rows)
        if rows:
            d = np.sort(np.array(rows), axis=0)
            m = len(rows)
            out[g] = 0.5 * (d[(m - 1) // 2] + d[m // 2])
    return out, counts


@settings(max_examples=150, deadline=None)
@given(size=st.integers(1, 8), steps=st.lists(_STEP, min_size=1, max_size=40))
def test_sliding_medians_equal_a_sort_of_the_window(size, steps):
    tracker = SlidingDiffMedians(2, 6, size)
    window: list = []
    for first, second, ok0, ok1, clear0 in steps:
        diffs = np.array([first, second])
        tracker.push(diffs, np.array([ok0, ok1]))
        window.append([first if ok0 else None, second if ok1 else None])
        window = window[-size:]
        if clear0:
            tracker.clear(0)
            for entry in window:
                entry[0] = None
        want, counts = _reference(window, 2, 6)
        np.testing.assert_array_equal(tracker.counts(), counts)
        np.testing.assert_array_equal(tracker.medians(), want)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3),
                min_size=4, max_size=4))
def test_median_of_three_others_equals_the_median_of_the_others(rows):
    values = np.array(rows)
    got = median_of_three_others(values)
    for k in range(4):
        np.testing.assert_array_equal(np.abs(got[k]),
                                      np.abs(np.median(np.delete(values, k, axis=0), axis=0)))


def test_median_of_three_others_declines_what_a_sort_must_do():
    assert median_of_three_others(np.ones((3, 6))) is None  # not four IMUs
    v = np.ones((4, 6))
    v[2, 1] = np.nan
    assert median_of_three_others(v) is None  # a NaN sorts last: only a sort knows
