"""The numerical core shared by the LS-SVM estimators.

Suykens' LS-SVM with bias solves the bordered system

    [ 0   1'          ] [ b     ]   [ 0 ]
    [ 1   K + I/gamma ] [ alpha ] = [ y ]

Here it is solved through one Cholesky factor of ``H = K + I/gamma``:
``v = H\\y``, ``nu = H\\1``, ``b = 1'v / 1'nu``, ``alpha = v - b nu``. Every
output column of a multi-output problem reuses the same factor.

Leave-one-out residuals have the closed form ``r_i = alpha_i / [A^-1]_ii`` with
``[A^-1]_ii = [H^-1]_ii - nu_i^2 / 1'nu`` (A the bordered matrix), so model
selection needs no refits. For a grid of ``gamma`` values the kernel matrix is
reduced to tridiagonal form once and every ``gamma`` then costs O(n^2).

Jitter policy
-------------
``H`` is positive definite in exact arithmetic for any positive semi-definite
kernel and ``gamma > 0``. Rounding can break that when ``1/gamma`` is below the
rounding error of ``K`` (``gamma`` around 1e12 and above, duplicate samples,
very wide RBF kernels). Then :func:`cholesky_jittered` adds
``j = 10^k * n * eps * mean(diag(K))`` to the diagonal for the smallest
``k = 0, 1, ..., 8`` that factorises, and warns with :class:`JitterWarning`.
The added ridge is at most ``1e8 * n * eps`` of the kernel's scale (about
``2e-8 * n`` relative), far below any meaningful ``1/gamma``. If even that does
not factorise, the kernel is not positive semi-definite (a bad callable, a
``poly`` kernel with negative ``coef0``...) and a :class:`numpy.linalg.LinAlgError`
says so; a NaN is never returned silently.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg

FloatArray = npt.NDArray[np.float64]

#: kernels that :func:`kernel_matrix` knows by name
KERNELS = ("rbf", "linear", "poly")

#: number of jitter steps tried (10^0 ... 10^8 times the base jitter)
_JITTER_STEPS = 9


class JitterWarning(UserWarning):
    """``K + I/gamma`` was not numerically positive definite; a jitter was added."""


def kernel_matrix(
    X: FloatArray,
    Y: FloatArray,
    kernel: str | Callable[..., Any],
    *,
    sigma: float,
    degree: int = 3,
    coef0: float = 1.0,
    kernel_params: dict[str, Any] | None = None,
) -> FloatArray:
    """The kernel matrix ``k(X_i, Y_j)``, through :mod:`sklearn.metrics.pairwise`.

    Parameters
    ----------
    X, Y
        Samples, shapes ``(n, d)`` and ``(m, d)``.
    kernel
        ``"rbf"``: ``exp(-|x - y|^2 / (2 sigma^2))``; ``"linear"``: ``x'y``;
        ``"poly"``: ``(x'y / d + coef0)^degree``; or a callable ``k(x, y)``
        on two 1-D samples returning a float, called with ``kernel_params``.
    sigma
        RBF width (ignored by the other kernels).
    degree, coef0
        Polynomial kernel parameters.
    kernel_params
        Extra keyword arguments of a callable kernel.

    Returns
    -------
    ndarray of shape (n, m)
    """
    from sklearn.metrics.pairwise import pairwise_kernels

    if callable(kernel):
        return np.asarray(pairwise_kernels(X, Y, metric=kernel, **(kernel_params or {})))
    if kernel == "rbf":
        return pairwise_kernels(X, Y, metric="rbf", gamma=0.5 / sigma**2)
    if kernel == "linear":
        return pairwise_kernels(X, Y, metric="linear")
    if kernel == "poly":
        return pairwise_kernels(
            X, Y, metric="poly", degree=degree, coef0=coef0, gamma=1.0 / X.shape[1]
        )
    raise ValueError(f"kernel must be one of {KERNELS} or a callable, got {kernel!r}")


def rbf_from_squared_distances(D: FloatArray, sigma: float) -> FloatArray:
    """The RBF kernel of width ``sigma`` from squared distances ``D``, overwriting ``D``.

    The same operations as :func:`sklearn.metrics.pairwise.rbf_kernel` after
    its distances, so a grid of widths computes the distances once and gets
    the kernels :func:`kernel_matrix` would give.
    """
    D *= -0.5 / sigma**2
    return np.exp(D, out=D)


def jitter_ladder(n: int, diagonal: FloatArray) -> tuple[float, ...]:
    """The jitters tried in turn: ``10^k n eps mean(|diagonal|)``, k = 0 ... 8.

    ``diagonal`` is that of the matrix to factorise (``K + I/gamma``, or the
    tridiagonal ``T`` of ``K``, whose trace is the same as ``K``'s); a zero
    diagonal counts as scale 1.
    """
    scale = float(np.mean(np.abs(diagonal)))
    base = n * np.finfo(np.float64).eps * (scale if scale > 0 else 1.0)
    return tuple(base * 10.0**k for k in range(_JITTER_STEPS))


def cholesky_jittered(
    H: FloatArray, *, what: str = "K + I/gamma"
) -> tuple[tuple[FloatArray, bool], float]:
    """Cholesky factor of a symmetric matrix, adding the smallest working jitter.

    Parameters
    ----------
    H
        Symmetric matrix, shape ``(n, n)``; overwritten by nothing (a copy is
        factorised).
    what
        How the matrix is named in warnings and errors.

    Returns
    -------
    factor
        ``(c, lower)`` as returned by :func:`scipy.linalg.cho_factor`.
    jitter
        What was added to the diagonal (0.0 when nothing was needed).

    Raises
    ------
    numpy.linalg.LinAlgError
        When even the largest jitter of the ladder does not factorise.
    ValueError
        When ``H`` holds a non-finite entry.
    """
    if not np.all(np.isfinite(H)):
        raise ValueError(f"{what} has non-finite entries: check the kernel and its parameters")
    n = H.shape[0]
    try:
        return scipy.linalg.cho_factor(H, lower=True, check_finite=False), 0.0
    except np.linalg.LinAlgError:
        pass
    ladder = jitter_ladder(n, np.diag(H))
    base = ladder[0]
    for jitter in ladder:
        try:
            factor = scipy.linalg.cho_factor(H + jitter * np.eye(n), lower=True)
        except np.linalg.LinAlgError:
            continue
        warnings.warn(
            f"{what} is not numerically positive definite; added {jitter:.3g} "
            f"({jitter / base:.0e} x n*eps*mean(diag)) to its diagonal",
            JitterWarning,
            stacklevel=3,
        )
        return factor, jitter
    raise np.linalg.LinAlgError(
        f"{what} is not positive definite even after adding {jitter:.3g} to its diagonal: "
        "the kernel is not positive semi-definite (check the kernel and its parameters)"
    )


def solve_bordered(
    factor: tuple[FloatArray, bool], Y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Solve the bordered LS-SVM system for every column of ``Y`` with one factor.

    Parameters
    ----------
    factor
        Cholesky factor of ``H = K + I/gamma`` from :func:`cholesky_jittered`.
    Y
        Targets, shape ``(n, m)``.

    Returns
    -------
    b : ndarray of shape (m,)
        Bias of every output.
    alpha : ndarray of shape (n, m)
        Dual coefficients.
    nu : ndarray of shape (n,)
        ``H \\ 1``, needed by the leave-one-out formula.
    """
    n = Y.shape[0]
    rhs = np.column_stack([np.ones(n), Y])
    sol = scipy.linalg.cho_solve(factor, rhs)
    nu, v = sol[:, 0], sol[:, 1:]
    b = v.sum(axis=0) / nu.sum()
    alpha = v - np.outer(nu, b)
    return b, alpha, nu


def loo_residuals(
    factor: tuple[FloatArray, bool], alpha: FloatArray, nu: FloatArray
) -> FloatArray:
    """Closed-form leave-one-out residuals ``y_i - f^(-i)(x_i)``, shape like ``alpha``.

    ``diag(H^-1)`` comes from the inverse of the triangular factor (n^3/3 flops,
    no second factorisation).
    """
    c, lower = factor
    L = np.tril(c) if lower else np.triu(c).T
    L_inv, info = scipy.linalg.lapack.dtrtri(L, lower=1)
    if info != 0:  # pragma: no cover - a Cholesky factor has a positive diagonal
        raise np.linalg.LinAlgError("triangular factor is singular")
    h_inv_diag = np.einsum("ij,ij->j", L_inv, L_inv)
    a_inv_diag = h_inv_diag - nu**2 / nu.sum()
    return alpha / a_inv_diag[:, None]


def _ldl_tridiagonal(diag: FloatArray, off: FloatArray) -> tuple[FloatArray, FloatArray, int]:
    """``L D L'`` of a symmetric tridiagonal matrix (LAPACK ``dpttrf``); info > 0: not PD."""
    if len(diag) == 1:  # the wrapper refuses an empty off-diagonal
        return diag, off, int(not diag[0] > 0)
    return scipy.linalg.lapack.dpttrf(diag, off)


def loo_path(
    K: FloatArray, Y: FloatArray, gammas: npt.ArrayLike, *, overwrite_k: bool = False
) -> FloatArray:
    """Leave-one-out residuals for every ``gamma`` of a grid, from one tridiagonal reduction.

    ``K = P T P'`` with ``P`` orthogonal and ``T`` tridiagonal (Householder,
    LAPACK ``dsytrd``, ``P`` formed by ``dorgqr``: 8n^3/3 flops; a full
    ``eigh`` goes on to the eigenvectors, which are not needed, and is 1.1-1.3
    times slower at n = 1000, ``benchmarks/bench_lssvm.py`` Table 4).
    Then ``H = P (T + I/gamma) P'`` and every ``gamma`` costs O(n^2):
    ``T + I/gamma = L D L'`` (``dpttrf``, O(n)), ``H^-1 [1, Y] = P (T + I/gamma)^-1
    P'[1, Y]``, and ``diag(H^-1)_i = sum_k (L^-1 P')_ki^2 / D_k``, one forward
    sweep over ``k`` for all gammas at once.

    ``K`` is positive semi-definite, but the rounding of ``T`` can make ``T +
    I/gamma`` indefinite when ``1/gamma`` is below it (``gamma`` around 1e12,
    duplicate samples). Then the smallest ``10^k n eps mean(diag K)``, k = 0 ...
    8, that factorises is added to ``1/gamma``: the jitter ladder of
    :func:`cholesky_jittered`, without its warning (the refit of the chosen
    point warns if it needs one).

    Parameters
    ----------
    K
        Kernel matrix, shape ``(n, n)``.
    Y
        Targets, shape ``(n, m)``.
    gammas
        Regularisation values, shape ``(g,)``.
    overwrite_k
        Let the reduction overwrite ``K`` (saves a copy of n^2 floats when the
        caller does not need ``K`` again).

    Returns
    -------
    ndarray of shape (g, n, m)
    """
    if not np.all(np.isfinite(K)):
        raise ValueError("kernel matrix has non-finite entries: check the kernel parameters")
    gammas = np.atleast_1d(np.asarray(gammas, dtype=np.float64))
    n, m, g_count = K.shape[0], Y.shape[1], len(gammas)
    lapack = scipy.linalg.lapack
    P = np.zeros((n, n), order="F")
    P[0, 0] = 1.0
    if n > 1:
        work = int(lapack.dsytrd_lwork(n, lower=1)[0])
        # K is symmetric, so its transpose (Fortran order) is K itself and can be reduced in place.
        c, diag, off, tau, _ = lapack.dsytrd(
            K.T, lower=1, lwork=max(work, 1), overwrite_a=overwrite_k
        )
        P[1:, 1:] = lapack.dorgqr(c[1:, :-1], tau, lwork=max(64 * n, 1))[0]
    else:
        diag, off = K[0].astype(np.float64), np.zeros(0)
    PT = P.T  # C-contiguous: row k is column k of P
    B = PT @ np.column_stack([np.ones(n), Y])
    pivots = np.empty((g_count, n))
    lower = np.empty((g_count, max(n - 1, 0)))
    Z = np.empty((n, g_count, m + 1))
    ladder = (0.0, *jitter_ladder(n, diag))
    for g, gamma in enumerate(gammas):
        for jitter in ladder:
            d, e, info = _ldl_tridiagonal(diag + (1.0 / gamma + jitter), off)
            if info == 0:
                break
        else:
            raise np.linalg.LinAlgError(
                f"K + I/gamma (gamma {gamma:g}) is not positive definite even after adding "
                f"{jitter:.3g} to its diagonal: the kernel is not positive semi-definite"
            )
        pivots[g], lower[g] = d, e
        Z[:, g, :] = lapack.dpttrs(d, e, B)[0] if n > 1 else B / d[0]
    solved = (P @ Z.reshape(n, -1)).reshape(n, g_count, m + 1)
    nu, v = solved[:, :, 0].T, solved[:, :, 1:].transpose(1, 0, 2)  # (g, n), (g, n, m)
    # diag(H^-1) for all gammas: W holds row k of L^-1 P' for each gamma in turn.
    inv_pivots = 1.0 / pivots
    W = np.repeat(PT[:1], g_count, axis=0)
    h_inv_diag = W**2 * inv_pivots[:, :1]
    square = np.empty_like(W)
    for k in range(1, n):
        W *= -lower[:, k - 1 : k]
        W += PT[k]
        np.square(W, out=square)
        square *= inv_pivots[:, k : k + 1]
        h_inv_diag += square
    nu_sum = nu.sum(axis=1)
    b = v.sum(axis=1) / nu_sum[:, None]  # (g, m)
    alpha = v - nu[:, :, None] * b[:, None, :]
    a_inv_diag = h_inv_diag - nu**2 / nu_sum[:, None]
    return alpha / a_inv_diag[:, :, None]


def loo_path_fixed_size(Z: FloatArray, Y: FloatArray, gammas: npt.ArrayLike) -> FloatArray:
    """Leave-one-out residuals of the fixed-size LS-SVM for every ``gamma``, from one ``eigh``.

    The fixed-size model is the ridge on the features ``Z`` (n, m) with an
    unpenalised bias; with the features held fixed its leave-one-out residual
    is ``e_i / (1 - h_i)``, ``e`` the training residual and ``h = 1/n +
    diag(Zc (Zc'Zc + I/gamma)^-1 Zc')`` the leverage (as in
    :meth:`LSSVMBase._fit_nystroem`). With ``Zc'Zc = V S V'`` and ``U = Zc V``,
    ``h = 1/n + (U o U) / (s + 1/gamma)`` and the fitted values are ``U (U'Yc)
    / (s + 1/gamma)``: one m x m eigendecomposition and O(n m) per ``gamma``
    instead of O(n m^2).

    Parameters
    ----------
    Z
        Features, shape ``(n, m)``.
    Y
        Targets, shape ``(n, p)``.
    gammas
        Regularisation values, shape ``(g,)``.

    Returns
    -------
    ndarray of shape (g, n, p)
    """
    if not np.all(np.isfinite(Z)):
        raise ValueError("Nystroem features have non-finite entries: check the kernel parameters")
    gammas = np.atleast_1d(np.asarray(gammas, dtype=np.float64))
    n = Z.shape[0]
    Zc = Z - Z.mean(axis=0)
    Yc = Y - Y.mean(axis=0)
    s, V = scipy.linalg.eigh(Zc.T @ Zc)
    s = np.maximum(s, 0.0)  # Zc'Zc is semi-definite; rounding can make s slightly negative
    U = Zc @ V
    shrink = 1.0 / (s[None, :] + 1.0 / gammas[:, None])  # (g, m)
    leverage = 1.0 / n + (U**2) @ shrink.T  # (n, g)
    coef = shrink[:, :, None] * (U.T @ Yc)[None]  # (g, m, p)
    fitted = np.einsum("nk,gkp->gnp", U, coef)
    return (Yc[None] - fitted) / (1.0 - leverage.T)[:, :, None]


def nystroem_map(
    Xs: FloatArray,
    kernel: str | Callable[..., Any],
    *,
    sigma: float,
    degree: int,
    coef0: float,
    kernel_params: dict[str, Any] | None,
    n_components: int,
    random_state: int | None,
) -> Any:
    """A :class:`sklearn.kernel_approximation.Nystroem` map fitted on ``Xs``, our kernel's way.

    The kernel parameters are translated as :func:`kernel_matrix` defines them
    (RBF width ``sigma``, ``poly`` scaled by ``1/d``). The landmarks depend on
    ``random_state`` and ``n`` only, not on the kernel, so every width of a
    grid gets the same ones.
    """
    from sklearn.kernel_approximation import Nystroem

    d = Xs.shape[1]
    if callable(kernel):
        params: dict[str, Any] = dict(kernel_params or {})
    elif kernel == "rbf":
        params = {"gamma": 0.5 / sigma**2}
    elif kernel == "poly":
        params = {"gamma": 1.0 / d, "degree": degree, "coef0": coef0}
    else:
        params = {}
    return Nystroem(
        kernel=kernel,
        n_components=n_components,
        random_state=random_state,
        **({"kernel_params": params} if callable(kernel) else params),
    ).fit(Xs)


# ---------------------------------------------------------------- estimator core


def standardization(X: FloatArray, standardize: bool) -> tuple[FloatArray, FloatArray]:
    """Per-feature mean and scale of ``X``; zeros and ones when ``standardize`` is False."""
    d = X.shape[1]
    if not standardize:
        return np.zeros(d), np.ones(d)
    scale = X.std(axis=0)
    # A constant column carries no information; scaling it by 1 keeps it harmless.
    scale[~(scale > np.finfo(np.float64).tiny * 1e3)] = 1.0
    return X.mean(axis=0), scale


def check_n_components(n_components: Any) -> None:
    """Refuse an ``n_components`` that is neither None (exact) nor a positive int (fixed-size)."""
    if n_components is not None and (
        not isinstance(n_components, int | np.integer) or n_components < 1
    ):
        raise ValueError(f"n_components must be a positive int or None, got {n_components!r}")


def default_sigma(n_features: int) -> float:
    """RBF width for standardised inputs: their typical distance scale, sqrt(d)."""
    return float(np.sqrt(max(n_features, 1)))


class LSSVMBase:
    """Parameters, fitting and decision function shared by the regressor and classifier.

    Not an estimator on its own; the public classes mix it with
    :class:`sklearn.base.BaseEstimator` and the matching sklearn mixin.
    """

    # Fitted attributes (declared for the type checker only: none exists before fit).
    x_mean_: FloatArray
    x_scale_: FloatArray
    sigma_: float
    X_fit_: FloatArray
    jitter_: float
    dual_coef_: FloatArray
    intercept_: float | FloatArray
    # What _fit_coded leaves for the subclass's fit, in the coded target units.
    _alpha: FloatArray
    _b: FloatArray
    _loo: FloatArray | None

    def __init__(
        self,
        gamma: float = 10.0,
        kernel: str | Callable[..., Any] = "rbf",
        sigma: float | None = None,
        degree: int = 3,
        coef0: float = 1.0,
        kernel_params: dict[str, Any] | None = None,
        standardize: bool = True,
        n_components: int | None = None,
        random_state: int | None = None,
        compute_loo: bool = False,
    ) -> None:
        self.gamma = gamma
        self.kernel = kernel
        self.sigma = sigma
        self.degree = degree
        self.coef0 = coef0
        self.kernel_params = kernel_params
        self.standardize = standardize
        self.n_components = n_components
        self.random_state = random_state
        self.compute_loo = compute_loo

    # -- parameters

    def _check_params(self) -> None:
        if not (isinstance(self.gamma, int | float | np.number) and np.isfinite(self.gamma)):
            raise ValueError(f"gamma must be a finite positive number, got {self.gamma!r}")
        if self.gamma <= 0:
            raise ValueError(f"gamma must be > 0, got {self.gamma!r}")
        if not callable(self.kernel) and self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS} or a callable, got {self.kernel!r}")
        if self.sigma is not None and not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be a finite number > 0 or None, got {self.sigma!r}")
        check_n_components(self.n_components)

    def _kernel(self, X: FloatArray, Y: FloatArray) -> FloatArray:
        return kernel_matrix(
            X,
            Y,
            self.kernel,
            sigma=self.sigma_,
            degree=self.degree,
            coef0=self.coef0,
            kernel_params=self.kernel_params,
        )

    # -- fitting

    def _fit_coded(self, X: FloatArray, Y: FloatArray) -> None:
        """Fit on validated float64 ``X (n, d)`` and coded targets ``Y (n, m)``.

        Sets ``x_mean_``, ``x_scale_``, ``sigma_``, ``X_fit_``, ``jitter_`` and
        returns nothing; the caller turns ``self._alpha``, ``self._b`` and
        ``self._loo`` (in the coded units) into public attributes.
        """
        self._check_params()
        n, d = X.shape
        self.x_mean_, self.x_scale_ = standardization(X, self.standardize)
        # C order, so that a model loaded from a file (always C order) sums in the same order.
        Xs = np.ascontiguousarray((X - self.x_mean_) / self.x_scale_)
        self.sigma_ = float(self.sigma) if self.sigma is not None else default_sigma(d)
        if self.n_components is None or self.n_components >= n:
            K = self._kernel(Xs, Xs)
            H = K  # K is not needed again: add the ridge in place
            H[np.diag_indices(n)] += 1.0 / self.gamma
            factor, self.jitter_ = cholesky_jittered(H)
            b, alpha, nu = solve_bordered(factor, Y)
            self._loo = loo_residuals(factor, alpha, nu) if self.compute_loo else None
            self.X_fit_ = Xs
        else:
            b, alpha = self._fit_nystroem(Xs, Y)
        if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(b))):  # pragma: no cover
            raise FloatingPointError("LS-SVM solution is not finite; check the inputs' scale")
        self._alpha, self._b = alpha, b

    def _fit_nystroem(self, Xs: FloatArray, Y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Fixed-size LS-SVM: the primal problem on Nystroem features, bias unpenalised.

        With features ``Z`` (n, m) centred to ``Zc``, ``w = (Zc'Zc + I/gamma)^-1 Zc'Yc``
        and ``b = mean(Y) - mean(Z) w``; since ``Z = K(X, landmarks) N'``, the model
        is again ``K(x, landmarks) (N'w) + b``, the exact model's form.
        """
        n = Xs.shape[0]
        assert self.n_components is not None  # _fit_coded comes here for an int only
        nys = nystroem_map(
            Xs,
            self.kernel,
            sigma=self.sigma_,
            degree=self.degree,
            coef0=self.coef0,
            kernel_params=self.kernel_params,
            n_components=int(self.n_components),
            random_state=self.random_state,
        )
        Z = nys.transform(Xs)
        z_mean = Z.mean(axis=0)
        y_mean = Y.mean(axis=0)
        Zc = Z - z_mean
        M = Zc.T @ Zc + np.eye(Z.shape[1]) / self.gamma
        factor, self.jitter_ = cholesky_jittered(M, what="Z'Z + I/gamma")
        W = scipy.linalg.cho_solve(factor, Zc.T @ (Y - y_mean))
        b = y_mean - z_mean @ W
        self._loo = None
        if self.compute_loo:
            # Exact leave-one-out of the primal ridge on these (fixed) features.
            hat = 1.0 / n + np.einsum("ij,ij->i", scipy.linalg.cho_solve(factor, Zc.T).T, Zc)
            self._loo = (Y - Z @ W - b) / (1.0 - hat)[:, None]
        self.X_fit_ = nys.components_
        return b, nys.normalization_.T @ W

    # -- prediction

    def _decision(self, X: FloatArray) -> FloatArray:
        """``K(x, X_fit_) dual_coef_ + intercept_`` in 2-D (n, outputs)."""
        Xs = (X - self.x_mean_) / self.x_scale_
        coef = self.dual_coef_.reshape(self.X_fit_.shape[0], -1)
        return self._kernel(Xs, self.X_fit_) @ coef + np.atleast_1d(self.intercept_)
