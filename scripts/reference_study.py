#!/usr/bin/env python3
"""The reference study's calibration, as its script did it: the baseline of scripts/bench.py.

    python scripts/reference_study.py FILE.csv

This is not robokin code and uses none of it.  It is the study's method written out so that
``scripts/bench.py`` can time it as a whole process against ``robokin calibrate`` (docs/speed.md,
docs/benchmarks.md): the CSV read row by row with ``csv.reader``, the arm's
position written as a float32 basis that is linear in the three link lengths,

    p(q) = l1 · e_z + l2 · (c1 c2, s1 c2, s2) + l3 · (c1 c23, s1 c23, s23),

and the mean squared position error minimised by Nelder–Mead (``scipy.optimize.fmin``,
``ftol=1e-9``) from l = (2, 2, 2).  It prints the estimate and the MSE before and after; it
writes no file and draws no plot.
"""

import csv
import sys

import numpy as np
from scipy.optimize import fmin


def read_csv(path):
    """The file's rows as a float32 array, and its header's column numbers."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = []
        for row in reader:
            if not row or row[0].startswith("#"):
                continue
            rows.append([float(v) for v in row])
    data = np.array(rows, dtype=np.float32)
    return data, {name: i for i, name in enumerate(header)}


def make_basis(q1, q2, q3):
    """(N, 3, 3) float32: p = basis @ [l1, l2, l3] for each sample."""
    c1, s1 = np.cos(q1), np.sin(q1)
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    basis = np.zeros((len(q1), 3, 3), dtype=np.float32)
    basis[:, 2, 0] = 1.0
    basis[:, 0, 1], basis[:, 1, 1], basis[:, 2, 1] = c1 * c2, s1 * c2, s2
    basis[:, 0, 2], basis[:, 1, 2], basis[:, 2, 2] = c1 * c23, s1 * c23, s23
    return basis


def fit(basis, measured, start=(2.0, 2.0, 2.0)):
    """Nelder–Mead on the mean squared error: the lengths and the objective function."""

    def mse(lengths):
        p = basis @ np.asarray(lengths, dtype=np.float32)
        return float(np.mean(np.sum((p - measured) ** 2, axis=1)))

    return fmin(mse, list(start), ftol=1e-9, disp=False), mse


def main(path):
    data, column = read_csv(path)
    q1, q2, q3 = (data[:, column[name]] for name in ("q1", "q2", "q3"))
    measured = data[:, [column["x"], column["y"], column["z"]]]
    lengths, mse = fit(make_basis(q1, q2, q3), measured)
    print("l =", ", ".join(f"{v:.6f}" for v in lengths))
    print(f"MSE {mse([2.0, 2.0, 2.0]):.6g} -> {mse(lengths):.6g} m^2 ({len(data)} samples)")


if __name__ == "__main__":
    main(sys.argv[1])
