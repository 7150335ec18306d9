"""The weighted residuals of a calibration and their exact Jacobian.

Positions [m] are divided by σ_pos; orientation residuals, the rotation vectors of
``R_measᵀ R_pred`` [rad], by σ_rot.  The Jacobian chains the elementary-step derivatives of
:mod:`robokin.kinematics.serial` through the parameter model's ``D``
(:mod:`robokin.calibration.parameters`) and,
for orientations, through the inverse left Jacobian of SO(3)'s logarithm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import cast

import numpy as np

from robokin.calibration.chain_model import ParameterModel
from robokin.calibration.least_squares import Normal
from robokin.calibration.prior import Prior
from robokin.io.measurements import Measurements
from robokin.kinematics.aot import Kernels
from robokin.kinematics.batch import PointResiduals, in_slices, joint_trig, tool_positions
from robokin.kinematics.serial import (
    GRAM_WEIGHT,
    POSITIONS_WEIGHT,
    Packed,
    compiled_steps,
    evaluate,
    pack,
    point_errors,
    point_gram,
    point_rows,
    turn_trig,
)
from robokin.model.dh import Table
from robokin.model.spatial import Array, BoolArray, log_jacobian_inverse, rotation_log

_QR_ROWS = 16384  # rows per block of r_factor
_BLOCK_SAMPLES = 4096  # samples per block of Residuals.factored (below batch.PARALLEL_MIN)


@dataclass(frozen=True)
class FitData:
    """The samples as the residual function sees them."""

    q: Array
    points: Array  # (N, K, 3) [m]
    rotations: Array | None  # (N, 3, 3)
    # what every evaluation of the same samples shares (the joints' cos and sin)
    memo: dict[str, Array] = field(default_factory=dict, compare=False, repr=False)


def fit_data(m: Measurements) -> FitData:
    """The samples of ``m`` in the form :class:`Residuals` takes."""
    return FitData(m.q, m.points, m.rotations)


@dataclass
class Residuals:
    """The weighted residual function of a model and data, with its exact Jacobian.

    A plain DH table seen at tool0 (the classic calibration of link lengths) goes through the
    compiled DH kernels of :mod:`robokin.kinematics.batch`
    (:class:`~robokin.kinematics.batch.PointResiduals`),
    which are faster than the general step chain and give the solver its
    normal equations without holding the Jacobian; the tests hold the two to the same
    residuals and Jacobian.  Every other model whose residuals are positions alone (a
    ``world``, markers, placement corrections, a URDF chain) goes through the compiled step
    chain (:func:`robokin.kinematics.serial.point_gram`), which gives them in the same form;
    the numpy step chain remains for measured orientations, the numpy backend and
    :meth:`both` (the tests hold the compiled Gram to the numpy chain's at 1e-12).

    The last two points evaluated are kept (the solver's iterate and its candidate), so
    the statistics and the result at the solution do not evaluate it again.
    """

    model: ParameterModel
    data: FitData
    w_pos: float
    w_rot: float
    history: list[float] = field(default_factory=list)  # MSE [m²] per iterate
    evaluations: list[float] = field(default_factory=list)  # MSE [m²] per residual evaluation
    _cache: dict[bytes, tuple[Array, Array]] = field(default_factory=dict)
    general: bool = False  # the step chain even where the DH kernels would do
    _errors: tuple[bytes, Array] | None = None  # the last residuals of factored, unweighted
    _grams: dict[bytes, tuple[Array, Array]] = field(default_factory=dict)  # r, AᵀA by v
    # rows towards nominal (robokin.calibration.prior), in the units of the weighted residuals: they
    # enter normal and factored, never the residuals (N, width) those return
    prior: Prior | None = None

    @property
    def width(self) -> int:
        """The residuals per sample: three per marker, and three for the orientation where it
        is measured and modelled."""
        oriented = self.data.rotations is not None and self.model.orientation
        return 3 * self.data.points.shape[1] + 3 * oriented

    def _dh(self, v: Array) -> PointResiduals | None:
        """The residuals at ``v`` as the DH kernels take them, or None where they do not
        apply."""
        if self.general or not isinstance(self.model.table, Table):
            return None  # not evaluating the step values only to learn that
        _, slots, D = self.model.jacobian_slots(v)
        form = self.model.dh_form(slots, D)
        if form is None:
            return None
        table = self.model.table_at(v)
        assert isinstance(table, Table)
        if "trig" not in self.data.memo:  # the joints' cos and sin, the same at every point
            self.data.memo["trig"] = joint_trig(table, self.data.q)
        points = self.data.points[:, 0]
        return PointResiduals(table, self.data.q, points, form, self.w_pos, self.data.memo["trig"])

    def _positions_only(self) -> bool:
        """Whether the residuals are positions alone (what the compiled step chain gives)."""
        return self.data.rotations is None or self.model.chain.marker_rotation is None

    def _steps(self, v: Array, derivatives: bool) -> tuple[Kernels, Packed, Array] | None:
        """The compiled step chain's kernels, the chain packed at ``v`` (with the Jacobian's
        slots and ``D`` when ``derivatives``) and the joints' cos and sin; None where the
        numpy step chain runs (the numpy backend, or orientations measured)."""
        q = self.data.q
        if not self._positions_only() or not len(q):
            return None
        kernels = compiled_steps(
            len(q), q.shape[1], GRAM_WEIGHT if derivatives else POSITIONS_WEIGHT
        )
        if kernels is None:
            return None
        if derivatives:
            values, slots, D = self.model.jacobian_slots(v)
            packed = pack(self.model.chain, values, slots, D)
        else:
            packed = pack(self.model.chain, self.model.values(v)[0])
        key = f"turns {packed.turns}"  # the same at every point
        if key not in self.data.memo:
            self.data.memo[key] = turn_trig(kernels, packed, q)
        return kernels, packed, self.data.memo[key]

    def _gram(self, v: Array) -> tuple[Array, Array] | None:
        """The weighted residuals ``(N, 3K)`` and ``AᵀA`` of ``A = [J | r]`` at ``v`` from the
        compiled step chain (None where it does not run); the last two are kept."""
        key = v.tobytes()
        if key in self._grams:
            return self._grams[key]
        steps = self._steps(v, True)
        if steps is None:
            return None
        kernels, packed, trig = steps
        out = np.empty((len(self.data.q), 3 * self.data.points.shape[1]))
        G = point_gram(kernels, packed, self.data.q, trig, self.data.points, self.w_pos, out)
        while len(self._grams) >= 2:  # the iterate's and the candidate's
            self._grams.pop(next(iter(self._grams)))
        self._grams[key] = (out, G)
        return out, G

    def raw(self, v: Array) -> tuple[Array, Array | None]:
        """Position errors ``(N, K, 3)`` [m] and rotation vectors ``(N, 3)`` [rad] (or None)."""
        key, N = v.tobytes(), len(self.data.q)
        if self.w_pos == 1.0 and self.data.rotations is None:
            # at hand: the weighted residuals are the errors themselves
            if self._errors is not None and self._errors[0] == key:
                return self._errors[1].reshape(N, -1, 3), None
            if key in self._cache:
                return self._cache[key][0].reshape(N, -1, 3), None
        fast = self._dh(v)
        if fast is not None:
            p = tool_positions(fast.table, fast.Q, trig=fast.trig)
            return (p - fast.points)[:, None, :], None
        steps = self._steps(v, False)
        if steps is not None:
            kernels, packed, trig = steps
            return point_errors(kernels, packed, self.data.q, trig, self.data.points), None
        values, _ = self.model.values(v)
        e = evaluate(self.model.chain, values, self.data.q)
        rot = None
        if e.rotation is not None and self.data.rotations is not None:
            rot = rotation_log(np.einsum("nki,nkj->nij", self.data.rotations, e.rotation))
        return e.points - self.data.points, rot

    def both(self, v: Array) -> tuple[Array, Array]:
        """The weighted residuals ``(m,)`` and their Jacobian ``(m, p)`` at ``v``."""
        key = v.tobytes()
        if key in self._cache:
            return self._cache[key]
        fast = self._dh(v)
        if fast is not None:
            r_dh, J_dh = fast.evaluate()
            return self._keep(key, (r_dh.ravel(), J_dh.reshape(-1, J_dh.shape[2])))
        values, slots, D = self.model.jacobian_slots(v)
        e = evaluate(self.model.chain, values, self.data.q, slots, contract=D)
        N, P = len(self.data.q), D.shape[1]
        assert e.d_points is not None
        dp = e.d_points.reshape(N, -1, P)  # (N, 3K, P)
        r = [(e.points - self.data.points).reshape(N, -1)]
        J = [dp]
        if self.w_pos != 1.0:
            r[0] *= self.w_pos
            J[0] *= self.w_pos
        if e.rotation is not None and self.data.rotations is not None:
            assert e.d_rotation is not None
            Rm = self.data.rotations
            phi = rotation_log(np.einsum("nki,nkj->nij", Rm, e.rotation))
            A = log_jacobian_inverse(phi) @ Rm.transpose(0, 2, 1)
            dr = e.d_rotation  # (N, 3, P)
            r.append(phi * self.w_rot)
            J.append(np.einsum("nij,njp->nip", A, dr) * self.w_rot)
        if len(r) == 1:
            return self._keep(key, (r[0].ravel(), J[0].reshape(-1, P)))
        return self._keep(
            key, (np.concatenate(r, axis=1).ravel(), np.concatenate(J, axis=1).reshape(-1, P))
        )

    def factored(
        self, v: Array, keep: BoolArray | None = None, data_only: bool = False, large: bool = False
    ) -> tuple[Array, Array]:
        """The weighted residuals ``(N, width)`` at ``v`` and the triangular factor
        ``(P + 1, P + 1)`` of ``A = [J | r]`` over the samples ``keep`` (a mask; None: all),
        with the prior's rows under it unless ``data_only`` (:func:`with_prior` adds them).
        ``large``: a large set's (:mod:`robokin.calibration.subset`), whose factor over a
        mask, too, comes from the Gram of the samples kept where it can.

        Block by block of samples (on :mod:`robokin.kinematics.batch`'s threads), each block's
        Jacobian reduced to its factor at once, so that the (m, P) Jacobian is never held: at 10⁶
        samples that is hundreds of megabytes not written.  The factor's first P columns are
        the R of J (RᵀR = JᵀJ); its Gram ``AᵀA`` holds JᵀJ, Jᵀr and rᵀr.
        """
        fast = self._dh(v)
        N = len(self.data.q)
        rotations = self.data.rotations is not None and self.model.orientation
        out = np.empty((N, self.width))
        if fast is not None and keep is None:
            if v.tobytes() in self._grams:  # evaluated by the solver
                out, G = self._grams[v.tobytes()]
            else:
                G = fast.gram(out)
            R_aug = _gram_factor(G)
            if R_aug is not None:
                if self.w_pos == 1.0:
                    self._errors = (v.tobytes(), out)
                return out, R_aug if data_only else self._with_prior(R_aug, v)
        if keep is not None and large and fast is None:
            kept = self._kept_factor(v, keep)
            if kept is not None:
                return kept[0], kept[1] if data_only else self._with_prior(kept[1], v)
        gram = None if fast is not None or keep is not None else self._gram(v)
        if gram is not None:  # the compiled step chain, as the DH kernels above
            R_aug = _gram_factor(gram[1])
            if R_aug is not None:
                if self.w_pos == 1.0:
                    self._errors = (v.tobytes(), gram[0])
                return gram[0], R_aug if data_only else self._with_prior(R_aug, v)
        stacked = self._block_factors(v, keep, fast, out)
        if self.w_pos == 1.0 and not rotations:
            self._errors = (v.tobytes(), out)
        R_aug = r_factor(stacked)
        return out, R_aug if data_only else self._with_prior(R_aug, v)

    def _kept_factor(self, v: Array, keep: BoolArray) -> tuple[Array, Array] | None:
        """:meth:`factored` over the samples ``keep`` from their Gram, by the compiled step
        chain (positions alone; the joints' cos and sin of every sample taken, not
        recomputed), with every sample's residuals; None where that chain does not run or the
        Gram is too ill-conditioned for its factor."""
        if not self._positions_only() or self._steps(v, True) is None:
            return None
        d = self.data
        part = FitData(d.q[keep], d.points[keep], None)
        part.memo.update({k: a[keep] for k, a in d.memo.items() if k.startswith("turns")})
        sub = Residuals(self.model, part, self.w_pos, self.w_rot, general=self.general)
        gram = sub._gram(v)
        R_aug = None if gram is None else _gram_factor(gram[1])
        if R_aug is None:
            return None
        positions, _ = self.raw(v)
        return positions.reshape(len(d.q), -1) * self.w_pos, R_aug

    def _block_factors(
        self, v: Array, keep: BoolArray | None, fast: PointResiduals | None, out: Array
    ) -> Array:
        """The factors of ``[J | r]`` block by block of samples (those ``keep`` marks),
        stacked in order, and the residuals into ``out`` (:meth:`_rows_of`)."""
        P = len(v)
        block = self._rows_of(v, fast)
        blocks: dict[int, Array] = {}
        compiled = fast is None and self._steps(v, True) is not None

        def run(a: int, b: int) -> None:
            for start in range(a, b, _BLOCK_SAMPLES):
                stop = min(start + _BLOCK_SAMPLES, b)
                A = block(start, stop)
                out[start:stop] = A[:, P].reshape(stop - start, -1)
                if keep is not None:
                    A = A.reshape(stop - start, -1, P + 1)[keep[start:stop]].reshape(-1, P + 1)
                blocks[start] = r_factor(A, _CACHE_ROWS) if compiled else _r(A)

        in_slices(len(self.data.q), run)
        return np.vstack([blocks[a] for a in sorted(blocks)])  # in order: deterministic

    def _rows_of(self, v: Array, fast: PointResiduals | None) -> Callable[[int, int], Array]:
        """``block(a, b)``: the weighted rows ``[J | r]`` at ``v`` of samples a:b, sample by
        sample: the DH kernels' (``fast``), the compiled step chain's, or the numpy step
        chain's."""
        P, d = len(v), self.data
        steps = None if fast is not None else self._steps(v, True)

        def block(a: int, b: int) -> Array:
            if fast is not None:
                trig = None if fast.trig is None else fast.trig[a:b]
                r, J = replace(fast, Q=fast.Q[a:b], points=fast.points[a:b], trig=trig).evaluate()
                return np.concatenate([J.reshape(-1, P), r.reshape(-1, 1)], axis=1)
            if steps is not None:
                kernels, packed, trig = steps
                return point_rows(kernels, packed, d.q[a:b], trig[a:b], d.points[a:b], self.w_pos)
            turns = None if d.rotations is None else d.rotations[a:b]
            part = FitData(d.q[a:b], d.points[a:b], turns)
            sub = Residuals(self.model, part, self.w_pos, self.w_rot, general=self.general)
            r, J = sub.both(v)
            return np.concatenate([J, r.reshape(-1, 1)], axis=1)

        return block

    def reweighted(self, v: Array, weigh: Callable[[Array], tuple[Array, Array, Array]]) -> Normal:
        """The normal equations at ``v`` of a robust loss, with its cost in place of ``rᵀr``:
        ``weigh(r)`` gives, for the weighted residuals ``r`` (a block's, flat), the weights
        of their curvature ``JᵀCJ`` and of their gradient ``Jᵀ(g r)``, and their costs.
        Block by block as :meth:`factored`, never holding J; records the position MSE in
        :attr:`evaluations` (:mod:`robokin.calibration.robust`)."""
        P, N, K3 = len(v), len(self.data.q), 3 * self.data.points.shape[1]
        block = self._rows_of(v, self._dh(v))
        parts: dict[int, tuple[Array, Array, float, float]] = {}

        def run(a: int, b: int) -> None:
            JTJ, JTr, cost, positions = np.zeros((P, P)), np.zeros(P), 0.0, 0.0
            for start in range(a, b, _BLOCK_SAMPLES):
                stop = min(start + _BLOCK_SAMPLES, b)
                A = block(start, stop)
                J, r = A[:, :P], A[:, P]
                curvature, gradient, costs = weigh(r)
                e = r.reshape(stop - start, -1)[:, :K3]
                positions += float(np.einsum("ij,ij->", e, e))
                cost += float(np.sum(costs))
                JTr += J.T @ (gradient * r)
                J *= np.sqrt(curvature)[:, None]
                JTJ += J.T @ J
            parts[a] = JTJ, JTr, cost, positions

        in_slices(N, run)
        order = [parts[a] for a in sorted(parts)]  # in order: deterministic
        self.evaluations.append(sum(p[3] for p in order) / self.w_pos**2 / (N * K3) * 3)
        return Normal(np.sum([p[0] for p in order], axis=0), np.sum([p[1] for p in order], axis=0),
                      sum(p[2] for p in order))  # fmt: skip  # a robust loss has no prior

    def _with_prior(self, R_aug: Array, v: Array) -> Array:
        return with_prior(R_aug, self.prior, v)

    def _keep(self, key: bytes, out: tuple[Array, Array]) -> tuple[Array, Array]:
        while len(self._cache) >= 2:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = out
        return out

    def normal(self, v: Array) -> Normal:
        """The normal equations at ``v`` (for :func:`robokin.calibration.least_squares.
        levenberg_marquardt`); each call records the MSE in :attr:`evaluations`."""
        key = v.tobytes()
        fast = None if key in self._cache else self._dh(v)
        if fast is not None:
            out = np.empty((len(self.data.q), 3))
            G = fast.gram(out)
            while len(self._grams) >= 2:  # the iterate's and the candidate's
                self._grams.pop(next(iter(self._grams)))
            self._grams[key] = (out, G)
            at = Normal.of_gram(G)
            self.evaluations.append(at.ssr / self.w_pos**2 / len(self.data.q))
        else:
            gram = None if key in self._cache else self._gram(v)
            if gram is not None:
                at = Normal.of_gram(gram[1])
                self.evaluations.append(at.ssr / self.w_pos**2 / gram[0].size * 3)
            else:
                r, J = self.both(v)
                self.evaluations.append(self._mse_of(r))
                at = Normal.of(r, J)
        return at if self.prior is None else self.prior.add_to(at, v)

    def residuals(self, v: Array) -> Array:
        """The weighted residuals at ``v`` (no derivatives unless they are at hand); each call
        records the MSE in :attr:`evaluations`."""
        key = v.tobytes()
        if key in self._cache:
            r = self._cache[key][0]
            self.evaluations.append(self._mse_of(r))
            return r
        pos, rot = self.raw(v)
        self.evaluations.append(mse(pos))
        N = len(self.data.q)
        r = pos.reshape(N, -1)
        if self.w_pos != 1.0:  # (at unit weight the errors themselves, not a copy)
            r = r * self.w_pos
        if rot is not None:
            r = np.concatenate([r, rot * self.w_rot], axis=1)
        return r.ravel()

    def jacobian(self, v: Array) -> Array:
        r, J = self.both(v)
        self.history.append(self._mse_of(r))  # the Jacobian is evaluated once per iterate
        return J

    def _mse_of(self, r: Array) -> float:
        """The position MSE [m²] behind weighted residuals ``r`` (their first 3K per sample)."""
        positions = r.reshape(len(self.data.q), -1)[:, : 3 * self.data.points.shape[1]]
        return mse(positions / self.w_pos)


def with_prior(R_aug: Array, prior: Prior | None, v: Array) -> Array:
    """The factor of ``[J | r]`` with the prior's rows at ``v`` under it (``R_aug``: one
    without them)."""
    if prior is None or not len(prior.columns):
        return R_aug
    return r_factor(np.vstack([R_aug, prior.factor_rows(v)]))


def mse(errors: Array) -> float:
    """Mean over samples (and markers) of the squared 3-D position error [m²]."""
    flat = errors.reshape(-1, 3)
    return float(np.einsum("ij,ij->", flat, flat)) / flat.shape[0]


def _gram_factor(G: Array) -> Array | None:
    """The triangular factor of ``A = [J | r]`` from its Gram ``G = AᵀA`` (Cholesky), or None
    when the column-scaled J's condition number is :data:`GRAM_CONDITION` or more.

    Below that the factor's singular values and the inverse it gives are as accurate as a QR
    of A (relative error about 1e-16 × the condition number squared, below 1e-10); above it
    a QR keeps what the rank decisions of :mod:`robokin.calibration.identifiability` need.
    """
    P = G.shape[0] - 1
    d = np.sqrt(np.diag(G)[:P])
    if not np.all(d > 0.0):
        return None
    w = np.linalg.eigvalsh(G[:P, :P] / np.outer(d, d))
    if not w[0] > 0.0 or w[-1] / w[0] >= GRAM_CONDITION**2:
        return None
    R = np.linalg.cholesky(G[:P, :P]).T
    c = np.linalg.solve(R.T, G[:P, P])  # Qᵀr
    out = np.zeros((P + 1, P + 1))
    out[:P, :P], out[:P, P] = R, c
    out[P, P] = np.sqrt(max(float(G[P, P] - c @ c), 0.0))  # the part of r outside J's span
    return out


GRAM_CONDITION = 1e3  # the scaled condition number up to which the Gram's factor is used


def r_factor(A: Array, rows: int = _QR_ROWS) -> Array:
    """The p × p triangular factor R of a tall ``A = QR`` (up to the signs of its rows).

    By blocks of ``rows`` rows, then once more on their stacked factors: each block's work
    stays in cache, which one QR of the whole (3N, p) array does not (the compiled step
    chain's blocks of samples take :data:`_CACHE_ROWS`, two to three times faster than one
    QR of such a block).
    """
    if A.shape[0] <= 2 * rows:
        return _r(A) if A.shape[0] >= A.shape[1] else A
    blocks = [_r(A[k : k + rows]) for k in range(0, len(A), rows)]
    return _r(np.vstack(blocks))


_CACHE_ROWS = 512  # rows per QR of a compiled block of samples: (512, P + 1) doubles in cache


def _r(A: Array) -> Array:
    """``R`` of ``A = QR`` (numpy's stubs type every mode of qr as QRResult; mode="r" gives
    the array)."""
    return cast(Array, np.linalg.qr(A, mode="r"))
