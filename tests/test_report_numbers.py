"""The figures' numbers (robokin.calibration.report.numbers) are numpy's, to the bit and to the
count: histogram counts of values on and beside every edge, the percentile from its few
largest values, the error lengths computed once; by the compiled kernels built ahead of
time (robokin/calibration/report/_numba_numbers.py) as by numpy's passes."""

from __future__ import annotations

import numpy as np
import pytest

from robokin.calibration.report import numbers
from robokin.calibration.report.figures import _runs, sample_errors
from robokin.calibration.report.numbers import (
    column_counts,
    largest,
    lengths,
    percentile,
    square_sums,
)


@pytest.fixture(params=["compiled", "numpy"])
def path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """The compiled kernels (the build ahead of time, which ./scripts/test makes first) from
    any size, or numpy's passes at every size."""
    compiled = request.param == "compiled"
    monkeypatch.setattr(numbers, "COMPILED_FROM", 1 if compiled else 10**12)
    assert (numbers._kernels(10) is not None) == compiled
    return str(request.param)


def _numpys(values: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    table = values if values.ndim == 2 else values.reshape(-1, 1)
    return np.array([np.histogram(table[:, c], bins=n, range=(lo, hi))[0]
                     for c in range(table.shape[1])])  # fmt: skip


@pytest.mark.parametrize("seed", range(6))
def test_counts_are_numpys_with_values_on_beside_and_beyond_every_edge(
    seed: int, path: str
) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    lo = float(rng.normal()) * 10.0 ** rng.uniform(-9, 3)
    hi = lo + float(rng.uniform(0.1, 2.0)) * 10.0 ** rng.uniform(-9, 3)
    edges = np.linspace(lo, hi, n + 1)
    values = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), (300_001, 3))
    on = rng.random(values.shape) < 0.2  # exactly on an edge (lo and hi among them)
    values[on] = rng.choice(edges, on.sum())
    beside = rng.random(values.shape) < 0.1  # one unit in the last place either side
    values[beside] = np.nextafter(rng.choice(edges, beside.sum()),
                                  rng.choice([-np.inf, np.inf], beside.sum()))  # fmt: skip
    values[:3] = hi  # the last bin is closed
    got = column_counts(values, lo, hi, n)
    np.testing.assert_array_equal(got, _numpys(values, lo, hi, n))
    assert got.sum() == np.count_nonzero((values >= lo) & (values <= hi))
    one = np.histogram(values[:, 1], bins=n, range=(lo, hi))[0]
    np.testing.assert_array_equal(column_counts(values[:, 1], lo, hi, n)[0], one)


def test_counts_leave_to_numpy_what_they_cannot_count_as_it_does(path: str) -> None:
    rng = np.random.default_rng(3)
    values = rng.normal(size=(5000, 3))
    cases = [
        (values, -2.0, 2.0, 7),
        (values[:0], -1.0, 1.0, 5),  # no values
        (np.where(values > 2.5, np.nan, values), -2.0, 2.0, 9),  # NaN: left out
        (np.where(values > 2.5, np.inf, values), -2.0, 2.0, 9),  # infinity: beyond
        (values * 1e-9 + 1e6, 1e6 - 3e-9, 1e6 + 3e-9, 40),  # far from zero for its width
        (values, 0.5, 0.5, 4),  # an empty range: numpy widens it
    ]
    for table, lo, hi, n in cases:
        np.testing.assert_array_equal(column_counts(table, lo, hi, n), _numpys(table, lo, hi, n))


def _by_partition(values: np.ndarray, q: float) -> float:
    """The percentile as the plot took it before: one partition of all the values."""
    rank = (len(values) - 1) * q / 100.0
    below = int(np.floor(rank))
    above = min(below + 1, len(values) - 1)
    part = np.partition(values, [below, above])
    return float(part[below] + (part[above] - part[below]) * (rank - below))


@pytest.mark.parametrize("size", [1, 2, 1000, 79_999, 80_000, 400_001])
def test_the_percentile_is_one_partitions(size: int) -> None:
    rng = np.random.default_rng(size)
    parts = [rng.exponential(2.0, size), rng.exponential(0.5, size // 3 + 1)]
    parts[0][: size // 2] = 1.0  # ties
    for q in (0.0, 50.0, 99.5, 100.0):
        both = np.concatenate(parts)
        assert percentile(parts, q) == _by_partition(both, q)
        assert percentile(parts, q) == pytest.approx(np.percentile(both, q), rel=1e-15)


def test_the_percentile_of_values_with_nan_is_numpys_partition() -> None:
    rng = np.random.default_rng(8)
    parts = [rng.normal(size=200_000), rng.normal(size=100_000)]
    parts[1][::1000] = np.nan  # sorted last, as np.partition puts them
    both = np.concatenate(parts)
    assert percentile(parts, 99.5) == _by_partition(both, 99.5)
    assert np.isnan(_by_partition(both, 99.99)) and np.isnan(percentile(parts, 99.99))


def test_lengths_are_numpys_norms_computed_once_per_array(path: str) -> None:
    rng = np.random.default_rng(2)
    vectors = rng.normal(size=(10_001, 3)) * 1e-3
    first = lengths(vectors)
    assert np.array_equal(first, np.linalg.norm(vectors, axis=1))
    norms = np.linalg.norm(vectors, axis=1)
    assert largest(vectors) == (float(np.abs(vectors).max()), float(norms.max()))
    sums = np.einsum("ij,ij->j", vectors, vectors)
    np.testing.assert_allclose(square_sums(vectors), sums, rtol=1e-13, atol=0)
    assert lengths(vectors) is first and not first.flags.writeable
    other = vectors.copy()
    assert lengths(other) is not first and np.array_equal(lengths(other), first)
    # with one marker, each sample's error is its residual's length, as before
    old = np.sqrt(vectors[:, 0] ** 2 + vectors[:, 1] ** 2 + vectors[:, 2] ** 2)
    assert np.array_equal(sample_errors(vectors, len(vectors)), old)
    squares = vectors[:10_000, 0] ** 2 + vectors[:10_000, 1] ** 2 + vectors[:10_000, 2] ** 2
    two = np.sqrt(np.mean(squares.reshape(5000, 2), axis=1))  # two markers: their RMS
    assert np.array_equal(sample_errors(vectors[:10_000], 5000), two)


@pytest.mark.parametrize("n", [0, 1, 999, 1000, 1001, 123_457])
def test_runs_are_the_largest_of_each_run(n: int) -> None:
    values = np.random.default_rng(n).normal(size=n)
    size = 1000
    padded = np.full(-(-n // size) * size, -np.inf)
    padded[:n] = values
    np.testing.assert_array_equal(_runs(values, size), padded.reshape(-1, size).max(axis=1))


def test_the_summary_of_many_vectors_on_threads_and_with_nan(path: str) -> None:
    """Past batch.PARALLEL_MIN rows the compiled pass runs in slices (on threads): the lengths
    stay numpy's to the bit, the sums of squares numpy's to rounding, the largest exact; a
    NaN makes the largest NaN, as numpy's max."""
    rng = np.random.default_rng(9)
    vectors = rng.normal(size=(300_007, 3)) * np.array([1e-3, 2e-3, 5e-4])
    vectors[123_456] = [0.1, -0.3, 0.2]  # the largest, in a middle slice
    assert np.array_equal(lengths(vectors), np.linalg.norm(vectors, axis=1))
    assert largest(vectors) == (0.3, float(np.linalg.norm(vectors, axis=1)[123_456]))
    sums = np.einsum("ij,ij->j", vectors, vectors)
    np.testing.assert_allclose(square_sums(vectors), sums, rtol=1e-12, atol=0)
    broken = vectors.copy()
    broken[200_000, 1] = np.nan
    assert all(np.isnan(largest(broken)))
    assert np.isnan(lengths(broken)[200_000]) and np.isnan(square_sums(broken)[1])
