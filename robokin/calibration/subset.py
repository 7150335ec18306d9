"""Large calibrations: an evenly spread subset of the samples for what a subset decides as well.

From :data:`LARGE` fitted samples on, the solver first converges on an evenly spread subset of
about :data:`SUBSET` of them (its rows weighted so that its normal equations are the whole
set's in scale) and then on every sample from there, which takes two or three passes over
them instead of one per iteration; the registration of the set-up's start and the rank
decisions at the start, where the Gram of every sample cannot be factored accurately enough
for them, are made on the subset too.  The solution, its statistics and every figure of the
result are of all the samples (docs/calibration.md, "Large files").
"""

from __future__ import annotations

import numpy as np

from robokin.calibration.residuals import FitData, Residuals
from robokin.model.spatial import Array, IntArray

SUBSET = 32_768  # about this many samples decide what a subset can
LARGE = 4 * SUBSET  # from this many fitted samples on


def is_large(n_samples: int) -> bool:
    """Whether a calibration of ``n_samples`` fitted samples takes its subset first."""
    return n_samples >= LARGE


def spread(n_samples: int) -> IntArray:
    """The indices of the evenly spread subset of ``n_samples`` samples: every k-th, k the
    smallest stride that leaves at most :data:`SUBSET`."""
    stride = -(-n_samples // SUBSET)
    return np.arange(0, n_samples, stride)


def rows(a: Array | None, take: IntArray) -> Array | None:
    """``a``'s rows ``take``, contiguous (the kernels read rows in order), or None."""
    return None if a is None else np.ascontiguousarray(a[take])


def subset_data(data: FitData) -> FitData:
    """The samples of ``data`` that :func:`spread` takes, with the joints' cos and sin that
    ``data`` keeps already (the same numbers, taken instead of computed again)."""
    take = spread(len(data.q))
    q, points = rows(data.q, take), rows(data.points, take)
    assert q is not None and points is not None
    part = FitData(q, points, rows(data.rotations, take))
    part.memo.update({k: a[take] for k, a in data.memo.items() if k.startswith("turns")})
    return part


def subset_residuals(res: Residuals) -> Residuals:
    """``res`` on the subset :func:`spread` takes, its rows weighted by √(N / n) so that its
    normal equations are the whole set's in scale (a prior then weighs as it does there)."""
    part = subset_data(res.data)
    s = float(np.sqrt(len(res.data.q) / len(part.q)))
    return Residuals(res.model, part, res.w_pos * s, res.w_rot * s, general=res.general,
                     prior=res.prior)  # fmt: skip
