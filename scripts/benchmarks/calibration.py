"""``robokin.calibrate`` in this process against the closed-form least-squares floor and
the reference study's Nelder–Mead, with a profile of where its time goes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import optimize

import robokin
from benchmarks.common import (
    REFERENCE,
    STUDY_NOISE,
    STUDY_TRUTH,
    Report,
    fmt_n,
    fmt_ratio,
    fmt_time,
    profile,
    race,
    table_md,
    with_backend,
)
from robokin.calibration.simulation import simulate


def linear_floor(Q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """l1, l2, l3 of the anthropomorphic arm in closed form: p = l1 e_z + l2 u2(q) + l3 u3(q)."""
    q1, q2, q3 = Q.T
    c1, s1 = np.cos(q1), np.sin(q1)
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q2 + q3), np.sin(q2 + q3)
    A = np.zeros((Q.shape[0], 3, 3))
    A[:, 2, 0] = 1.0
    A[:, 0, 1], A[:, 1, 1], A[:, 2, 1] = c1 * c2, s1 * c2, s2
    A[:, 0, 2], A[:, 1, 2], A[:, 2, 2] = c1 * c23, s1 * c23, s23
    return np.linalg.lstsq(A.reshape(-1, 3), X.ravel(), rcond=None)[0]


def study_fmin(table: robokin.Table, Q: np.ndarray, X: np.ndarray, tight: bool) -> np.ndarray:
    """The reference study's method: Nelder–Mead on the summed squared error, here given
    robokin's fastest batched FK so that what is compared is the method."""

    def sse(lengths: np.ndarray) -> float:
        values = dict(zip(("l1", "l2", "l3"), lengths, strict=True))
        p = robokin.fk_batch(table.with_parameters(values), Q)[:, :3, 3]
        return float(np.sum((p - X) ** 2))

    if tight:  # the tolerances at which it reaches robokin's optimum (tests/test_calibration)
        return optimize.fmin(
            sse, [2.0, 2.0, 2.0], xtol=1e-10, ftol=1e-14, maxiter=20000, maxfun=40000, disp=False
        )
    return optimize.fmin(sse, [2.0, 2.0, 2.0], disp=False)  # scipy's defaults, as in the study


def calibration(sizes: list[int], fmin_max: int, quick: bool) -> dict[int, Any]:
    table = robokin.load_table("anthropomorphic")
    # the calibration's kernels, compiled (or loaded from numba's cache) before timing
    with_backend("numba", lambda: robokin.calibrate(table, simulate(table, 50, 0.01, seed=1)))()
    out = {}
    for n in sizes:
        m = simulate(table, n, STUDY_NOISE, STUDY_TRUTH, seed=7)
        found: dict[str, np.ndarray] = {}

        def keep(name: str, run: Callable[[], Any], found: dict = found) -> Callable[[], None]:
            def wrapped() -> None:
                result = run()
                if isinstance(result, robokin.CalibrationResult):
                    result = np.array([p.estimate for p in result.params])
                found[name] = np.asarray(result)

            return wrapped

        contenders = {
            "calibrate": keep("calibrate", lambda m=m: robokin.calibrate(table, m)),
            "calibrate numpy": keep(
                "calibrate numpy", with_backend("numpy", lambda m=m: robokin.calibrate(table, m))
            ),
            "lstsq": keep("lstsq", lambda m=m: linear_floor(m.q, m.x)),
        }
        if n <= fmin_max:
            basis = REFERENCE.make_basis(*m.q.astype(np.float32).T)
            measured = m.x.astype(np.float32)
            contenders["fmin basis"] = keep(
                "fmin basis", lambda b=basis, x=measured: REFERENCE.fit(b, x)[0]
            )
            contenders["fmin"] = keep("fmin", lambda m=m: study_fmin(table, m.q, m.x, False))
            contenders["fmin tight"] = keep(
                "fmin tight", lambda m=m: study_fmin(table, m.q, m.x, True)
            )
        rounds = {10**3: 15, 10**4: 9, 10**5: 5, 10**6: 3}.get(n, 3)
        r = race(
            contenders,
            2 if quick else rounds,
            budget=2.0 if quick else 6.0,
            warm=False,
            min_rounds=1 if n >= 10**6 else 3,
            once=("fmin tight",) if n >= 10**5 else (),
        )
        ours = found["calibrate"]
        agreement = {k: float(np.abs(v - ours).max()) for k, v in found.items() if k != "calibrate"}
        out[n] = {"race": r, "agreement": agreement, "estimate": ours}
    return out


def section_calibration(rep: Report) -> None:
    sizes = [10**3, 10**4] if rep.quick else [10**3, 10**4, 10**5, 10**6]
    fmin_max = 10**3 if rep.quick else 10**5
    key_n = sizes[-1] if rep.quick else 10**5
    cal = calibration(sizes, fmin_max, rep.quick)
    rep.md += _table(cal, fmin_max)
    m = simulate(robokin.load_table("anthropomorphic"), key_n, STUDY_NOISE, STUDY_TRUTH, seed=7)
    profiled = profile(lambda: robokin.calibrate(robokin.load_table("anthropomorphic"), m))
    rep.md += [
        f"### Where the time goes: robokin.calibrate at N = {fmt_n(key_n)}",
        "",
        "cProfile, own time per function (a lock's `acquire` is this thread waiting while"
        " the kernels run on their threads).",
        "",
        *profiled,
        "",
    ]
    _goals(rep, cal, key_n, fmin_max, profiled)


def _table(cal: dict[int, Any], fmin_max: int) -> list[str]:
    """The section's heading, its text and the table of times by N."""
    rows = []
    for n, entry in cal.items():
        r = entry["race"]
        rows.append(
            [fmt_n(n)]
            + [
                fmt_time(r.median(k))
                for k in (
                    "calibrate",
                    "calibrate numpy",
                    "lstsq",
                    "fmin basis",
                    "fmin",
                    "fmin tight",
                )
            ]
            + [
                fmt_ratio(r.ratio("calibrate", "lstsq")),
                fmt_ratio(r.ratio("fmin basis", "calibrate")),
                fmt_ratio(r.ratio("fmin", "calibrate")),
                ", ".join(f"{k} {v:.0e}" for k, v in entry["agreement"].items()),
            ]
        )
    return [
        "## Calibration in one process (anthropomorphic, l1 l2 l3)",
        "",
        f"Synthetic measurements as `data/measurements.csv` (σ = {STUDY_NOISE} m per axis, the"
        " study's lengths), N samples, already in memory.  *calibrate* is"
        " `robokin.calibrate(table, measurements)` (Levenberg–Marquardt with the exact"
        " Jacobian, identifiability analysis and statistics included) on the default backend"
        " (numba already loaded in this process); *calibrate numpy* with"
        " `ROBOKIN_BACKEND=numpy`; *lstsq* the closed-form linear least squares (`numpy.linalg."
        "lstsq` on p = l1·e_z + l2·u2(q) + l3·u3(q)), the floor; *fmin basis* the reference"
        " script's fit (`scipy.optimize.fmin(ftol=1e-9)` on its precomputed float32 basis);"
        " *fmin* Nelder–Mead with scipy's default tolerances calling robokin's fastest"
        " `fk_batch`, *fmin tight* the same at xtol 1e-10, ftol 1e-14 (the tolerances at which"
        f" it reaches robokin's optimum).  The fmin variants run up to N = {fmt_n(fmin_max)}.",
        "",
        *table_md(
            [
                "N",
                "calibrate",
                "calibrate numpy",
                "lstsq (floor)",
                "fmin basis",
                "fmin",
                "fmin tight",
                "calibrate / floor",
                "fmin basis / calibrate",
                "fmin / calibrate",
                "max |Δl| vs calibrate [m]",
            ],
            rows,
        ),
        "",
    ]


def _goals(
    rep: Report, cal: dict[int, Any], key_n: int, fmin_max: int, profiled: list[str]
) -> None:
    """The in-process calibration goals, with what the profile says when missed."""
    why = (
        "its largest own times: "
        + "; ".join(
            "{} ({})".format(*(cell.strip().strip("`") for cell in row.split("|")[1:4:2]))
            for row in profiled[2:5]
        )
        + " (profile in the calibration section)."
    )
    r = cal[min(key_n, fmin_max)]["race"]
    v = r.ratio("fmin basis", "calibrate")
    rep.goal(
        f"in-process `robokin.calibrate`, {fmt_n(key_n)} samples: ≥ 10× faster than fmin"
        " on the precomputed basis",
        fmt_ratio(v),
        v is not None and v >= 10,
        "the reference script's fit, in-process",
        f"calibrate {fmt_time(r.median('calibrate'))} against fmin on the basis"
        f" {fmt_time(r.median('fmin basis'))}; " + why,
    )
    r = cal[key_n]["race"]
    v = r.ratio("calibrate", "lstsq")
    rep.goal(
        f"in-process `robokin.calibrate`, {fmt_n(key_n)} samples: ≤ 3× the closed-form floor",
        fmt_ratio(v),
        v is not None and v <= 3,
        "numpy lstsq",
        f"calibrate {fmt_time(r.median('calibrate'))} against the floor"
        f" {fmt_time(r.median('lstsq'))}; " + why,
    )
