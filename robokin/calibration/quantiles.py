"""Student-t quantiles without scipy: the calibration's confidence intervals.

Importing ``scipy.stats`` or ``scipy.special`` would be a large share of a one-off
``robokin calibrate``, for one number.  The quantile is the root of the
t distribution's CDF, which for an integer number ν of degrees of freedom is a finite sum
(Abramowitz & Stegun 26.7.3–4): with θ = atan(t / √ν), the probability of ``|T| ≤ t`` is

- ν odd: (2/π)·(θ + sin θ·(cos θ + (2/3)·cos³θ + … + (2·4···(ν−3))/(1·3···(ν−2))·cos^(ν−2)θ));
- ν even: sin θ·(1 + (1/2)·cos²θ + … + (1·3···(ν−3))/(2·4···(ν−2))·cos^(ν−2)θ).

Newton's method on it starts from the Cornish–Fisher expansion in 1/ν (A&S 26.7.5, four
terms) and takes a few steps; from :data:`ASYMPTOTIC_DOF` degrees of freedom on, that
expansion alone is exact to rounding and no sum is needed.
"""

from __future__ import annotations

import math
from statistics import NormalDist

# From here on the expansion's error is below 1e-15 (relative) for the calibration's
# p = 0.975, and about 3e-11 as far out as p = 1 − 1e-12
ASYMPTOTIC_DOF = 1000


def t_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile (0 < p < 1) of Student's t with ``dof`` ≥ 1 degrees of freedom.

    Raises ``ValueError`` for ``p`` outside (0, 1) or ``dof`` < 1.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p!r}")
    if dof < 1 or dof != int(dof):
        raise ValueError(f"dof must be a whole number, at least 1, got {dof!r}")
    dof = int(dof)
    if p < 0.5:
        return -t_quantile(1.0 - p, dof)
    if p == 0.5:
        return 0.0
    if dof == 1:  # the Cauchy distribution
        return math.tan(math.pi * (p - 0.5))
    if dof == 2:
        return (2.0 * p - 1.0) / math.sqrt(2.0 * p * (1.0 - p))
    z = NormalDist().inv_cdf(p)
    if dof >= ASYMPTOTIC_DOF:
        return _cornish_fisher(z, dof)
    target = 2.0 * p - 1.0  # P(|T| ≤ t)
    log_norm = math.lgamma((dof + 1) / 2) - math.lgamma(dof / 2) - 0.5 * math.log(dof * math.pi)
    # P(|T| ≤ t) is increasing and concave for t > 0: from below the root, Newton's steps stay
    # below it and climb to it (quadratically near it; in a heavy tail far out, by about a
    # third of t a step), and from above, the first step lands below it
    t = max(_cornish_fisher(z, dof), z)
    for _ in range(400):
        density = math.exp(log_norm - (dof + 1) / 2 * math.log1p(t * t / dof))
        step = (target - _central(t, dof)) / (2.0 * density)
        t = max(t + step, 0.5 * t)
        if abs(step) <= 1e-15 * t:
            break
    return t


def _central(t: float, dof: int) -> float:
    """P(|T| ≤ t) for t ≥ 0 and an integer ``dof`` ≥ 2 (the module docstring's sums)."""
    theta = math.atan(t / math.sqrt(dof))
    c2 = math.cos(theta) ** 2
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for k in range(1, dof // 2):  # (2k − 1) / (2k) per term
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        return math.sin(theta) * total
    term = math.cos(theta)
    total = term
    for k in range(1, (dof - 1) // 2):  # 2k / (2k + 1) per term
        term *= c2 * (2 * k) / (2 * k + 1)
        total += term
    return 2.0 / math.pi * (theta + math.sin(theta) * total)


def _cornish_fisher(z: float, dof: int) -> float:
    """The t quantile from the normal quantile ``z``, to the fourth order in 1/ν."""
    z2 = z * z
    g1 = z * (z2 + 1) / 4
    g2 = z * ((5 * z2 + 16) * z2 + 3) / 96
    g3 = z * (((3 * z2 + 19) * z2 + 17) * z2 - 15) / 384
    g4 = z * ((((79 * z2 + 776) * z2 + 1482) * z2 - 1920) * z2 - 945) / 92160
    nu = float(dof)
    return z + (g1 + (g2 + (g3 + g4 / nu) / nu) / nu) / nu
