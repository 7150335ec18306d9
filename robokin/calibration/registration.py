"""Closed-form start values for the measuring set-up: instrument frame and markers.

The instrument frame (``world``) is the rigid registration of the nominal model's predicted
points onto the measured ones (Kabsch / Horn: the SVD of their cross-covariance), so that a
tracker anywhere, turned by any angle, is a fine start.  A marker's offset in ``tool0`` then
follows linearly from the tool frames; registration and marker steps alternate until they
agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robokin.model.spatial import Array, transform

_ROUNDS = 200  # alternations of registration and marker steps at most
_TOLERANCE = 1e-13  # [m] change of the markers at which they agree


@dataclass(frozen=True)
class Registration:
    """``world`` (4×4, base_link in the instrument frame), marker offsets ``(K, 3)`` in
    tool0 [m], marker 1's rotation in tool0 (3×3, or None) and the RMS of the remaining
    3-D position errors [m]."""

    world: Array
    markers: Array
    marker_rotation: Array | None
    rms: float


def kabsch(source: Array, target: Array) -> Array:
    """The rigid 4×4 ``T`` minimising ``Σ‖T·source_k − target_k‖²`` (points ``(M, 3)``)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    return _rotation_onto((source - cs).T @ (target - ct), cs, ct)


def _rotation_onto(H: Array, cs: Array, ct: Array) -> Array:
    """The rigid 4×4 turning points about ``cs`` onto points about ``ct`` whose
    cross-covariance is ``H`` (3 × 3; Kabsch: its SVD, without a reflection)."""
    U, _, Vt = np.linalg.svd(H)
    flip = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, flip]) @ U.T
    return transform(R, ct - R @ cs)


def mean_rotation(rotations: Array) -> Array:
    """The rotation nearest (in the chordal sense) to a set of rotations ``(M, 3, 3)``."""
    U, _, Vt = np.linalg.svd(rotations.sum(axis=0))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt


def register(
    tool: Array,
    measured: Array,
    markers: Array,
    *,
    fit_world: bool,
    fit_markers: bool,
    rotations: Array | None = None,
) -> Registration:
    """Start values from the nominal tool0 poses ``tool`` ``(N, 4, 4)`` and the measured
    points ``measured`` ``(N, K, 3)`` [m], from the nominal marker offsets ``markers``
    ``(K, 3)``.  ``rotations`` ``(N, 3, 3)``: measured orientations of marker 1, if any.

    The registration and marker steps alternate on the samples' moments
    (:class:`Moments`, one pass over the samples), so that each round costs the same at any N.
    """
    R_tool, p_tool = tool[:, :3, :3], tool[:, :3, 3]
    moments = Moments.of(R_tool, p_tool, measured)
    world, markers, _ = alternate(moments, np.eye(4), markers, fit_world, fit_markers)
    predicted = p_tool[:, None, :] + np.einsum("nij,kj->nki", R_tool, markers)
    predicted = predicted @ world[:3, :3].T + world[:3, 3]
    rms = float(np.sqrt(np.mean(np.sum((predicted - measured) ** 2, axis=2))))
    marker_rotation = None
    if rotations is not None and fit_markers:
        R = np.einsum("ij,njk->nik", world[:3, :3], R_tool)
        marker_rotation = mean_rotation(np.einsum("nji,njk->nik", R, rotations))
    return Registration(world, markers, marker_rotation, rms)


def alternate(
    moments: Moments, world: Array, markers: Array, fit_world: bool, fit_markers: bool
) -> tuple[Array, Array, bool]:
    """``world`` (4×4) and the marker offsets ``(K, 3)`` from these, registration and marker
    steps in turn on the samples' ``moments`` until the markers move by at most
    :data:`_TOLERANCE`; and whether they did within :data:`_ROUNDS` rounds (then they
    minimise the 3-D errors' sum of squares: each step is the exact least squares of its
    part given the other, one step where only one part is fitted)."""
    markers = np.array(markers, dtype=float)
    for _ in range(_ROUNDS if fit_markers else 1):
        if fit_world:
            world = moments.registration(markers)
        if not fit_markers:
            return world, markers, True
        new = moments.markers(world)
        change = float(np.abs(new - markers).max())
        markers = new
        if change <= _TOLERANCE or not fit_world:
            return world, markers, True
    return world, markers, False


@dataclass(frozen=True)
class Moments:
    """What the registration and marker steps need of the samples, about their means: with
    the predicted points ``s_nk = p_n + R_n m_k`` (tool0 poses ``R_n``, ``p_n``; markers
    ``m_k``) and the measured ``x_nk``, and ``~`` for a deviation from the mean over the
    samples (the points' mean ``ct`` over samples and markers):

    - ``A[k] = Σ_n p~_n x~_nkᵀ``, ``B[k, j] = Σ_n R~_n[:, j] x~_nkᵀ``, ``X[k] = Σ_n x~_nk``,
    - ``C = Σ_n R~_nᵀ p~_n``,

    from which the cross-covariance of the Kabsch registration of s onto x,
    ``H = Σ_k (A[k] + Σ_j m_kj B[k, j] + R̄ (m_k − m̄) X[k]ᵀ)``, and the marker step
    ``m_k = (1/N) Σ_n R_nᵀ R_wᵀ (x_nk − t_w − R_w p_n)``
    ``= R̄ᵀ (R_wᵀ (ct − t_w) − p̄) + (R̄ᵀ R_wᵀ X[k] + Σ_ab R_w[b, a] B[k, :, a, b] − C) / N``
    follow without another pass."""

    n: int
    p_mean: Array  # (3,)
    R_mean: Array  # (3, 3)
    ct: Array  # (3,)
    A: Array  # (K, 3, 3)
    B: Array  # (K, 3, 3, 3): [k, j, a, b]
    X: Array  # (K, 3)
    C: Array  # (3,)

    @classmethod
    def of(cls, R_tool: Array, p_tool: Array, measured: Array) -> Moments:
        N, K = measured.shape[:2]
        # one (N, 12 + 3K) array of R_n, p_n and x_n about its column means: its Gram holds
        # every sum (a deviation from the markers' own mean instead of ct leaves them alike)
        F = np.empty((N, 12 + 3 * K))
        F[:, :9].reshape(N, 3, 3)[:] = R_tool
        F[:, 9:12], F[:, 12:] = p_tool, measured.reshape(N, 3 * K)
        mean = F.mean(axis=0)
        F -= mean
        return cls.of_gram(N, mean, F.T @ F)

    @classmethod
    def of_frames(cls, N: int, mean: Array, G: Array) -> Moments:
        """:meth:`of_gram` from the moments of ``[x, y, z, o, points]`` (tool0's axes, which
        are R's columns, then its origin: :func:`robokin.kinematics.serial.frame_moments`)."""
        order = np.r_[np.arange(9).reshape(3, 3).T.ravel(), 9 : len(mean)]  # R's rows first
        return cls.of_gram(N, mean[order], G[np.ix_(order, order)])

    @classmethod
    def of_gram(cls, N: int, mean: Array, G: Array) -> Moments:
        """From the mean ``(12 + 3K,)`` of ``[R_n (by rows), p_n, x_n]`` over the N samples and
        their Gram about it."""
        K = (len(mean) - 12) // 3
        x_means = mean[12:].reshape(K, 3)
        ct = x_means.mean(axis=0)
        A = G[9:12, 12:].reshape(3, K, 3).transpose(1, 0, 2)
        B = G[:9, 12:].reshape(3, 3, K, 3).transpose(2, 1, 0, 3)
        C = np.einsum("aia->i", G[:9, 9:12].reshape(3, 3, 3))
        X = N * (x_means - ct)
        return cls(N, mean[9:12], mean[:9].reshape(3, 3), ct, A, B, X, C)

    def registration(self, markers: Array) -> Array:
        """The rigid 4×4 ``T`` minimising ``Σ‖T s_nk − x_nk‖²`` (:func:`kabsch` of the
        predicted points onto the measured)."""
        m_mean = markers.mean(axis=0)
        cs = self.p_mean + self.R_mean @ m_mean
        H = self.A.sum(axis=0) + np.einsum("kj,kjab->ab", markers, self.B)
        H += ((markers - m_mean) @ self.R_mean.T).T @ self.X
        return _rotation_onto(H, cs, self.ct)

    def markers(self, world: Array) -> Array:
        """The marker offsets ``(K, 3)`` that fit best through ``world``."""
        R_w, t_w = world[:3, :3], world[:3, 3]
        common = self.R_mean.T @ (R_w.T @ (self.ct - t_w) - self.p_mean)
        spread = self.X @ R_w @ self.R_mean + np.einsum("ba,kiab->ki", R_w, self.B) - self.C
        return common + spread / self.n
