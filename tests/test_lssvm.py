"""LS-SVM estimators: agreement with a direct bordered solve, closed-form LOO, stability."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics.pairwise import linear_kernel, polynomial_kernel, rbf_kernel
from sklearn.utils.estimator_checks import parametrize_with_checks

from gprwarn.lssvm import (
    JitterWarning,
    LSSVMClassifier,
    LSSVMClassifierCV,
    LSSVMRegressor,
    LSSVMRegressorCV,
)
from gprwarn.lssvm._base import kernel_matrix, loo_path, rbf_from_squared_distances

pytestmark = pytest.mark.usefixtures("single_threaded_blas")


# ---------------------------------------------------------------- references


def standardized(X: np.ndarray) -> np.ndarray:
    scale = X.std(axis=0)
    scale[scale == 0] = 1.0
    return (X - X.mean(axis=0)) / scale


def reference_kernel(Xs: np.ndarray, Ys: np.ndarray, kernel: str, sigma: float) -> np.ndarray:
    if kernel == "rbf":
        return rbf_kernel(Xs, Ys, gamma=0.5 / sigma**2)
    if kernel == "linear":
        return linear_kernel(Xs, Ys)
    return polynomial_kernel(Xs, Ys, degree=3, coef0=1.0, gamma=1.0 / Xs.shape[1])


def bordered_solve(K: np.ndarray, y: np.ndarray, gamma: float) -> tuple[float, np.ndarray]:
    """Suykens' full (n+1) x (n+1) system, solved directly by LU."""
    n = len(y)
    A = np.zeros((n + 1, n + 1))
    A[0, 1:] = A[1:, 0] = 1.0
    A[1:, 1:] = K + np.eye(n) / gamma
    sol = scipy.linalg.solve(A, np.r_[0.0, y])
    return sol[0], sol[1:]


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture
def data() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    X = rng.normal(size=(60, 3)) * np.array([1.0, 5.0, 0.1]) + np.array([0.0, 10.0, -3.0])
    y = np.sin(X[:, 0]) + 0.2 * X[:, 1] + 0.1 * rng.normal(size=60)
    return X, y


# ---------------------------------------------------------------- exact solution


@pytest.mark.parametrize("kernel", ["rbf", "linear", "poly"])
@pytest.mark.parametrize("gamma", [0.1, 10.0, 1e4])
def test_regressor_matches_direct_bordered_solve(data, kernel, gamma):
    X, y = data
    model = LSSVMRegressor(gamma=gamma, kernel=kernel, sigma=1.7).fit(X, y)
    Xs = standardized(X)
    K = reference_kernel(Xs, Xs, kernel, 1.7)
    b, alpha = bordered_solve(K, y, gamma)
    assert relative(model.dual_coef_, alpha) < 1e-8
    assert abs(model.intercept_ - b) <= 1e-8 * max(abs(b), np.abs(y).max())
    X_new = np.random.default_rng(1).normal(size=(15, 3)) + np.array([0.0, 10.0, -3.0])
    Xn = (X_new - X.mean(axis=0)) / X.std(axis=0)
    expected = reference_kernel(Xn, Xs, kernel, 1.7) @ alpha + b
    assert relative(model.predict(X_new), expected) < 1e-8


def test_classifier_matches_direct_bordered_solve_on_pm1_targets(data):
    X, y = data
    labels = np.where(y > np.median(y), "up", "down")
    model = LSSVMClassifier(gamma=3.0, sigma=2.0).fit(X, labels)
    Xs = standardized(X)
    b, alpha = bordered_solve(
        rbf_kernel(Xs, gamma=0.125), np.where(labels == "up", 1.0, -1.0), 3.0
    )
    assert list(model.classes_) == ["down", "up"]
    assert relative(model.dual_coef_, alpha) < 1e-8
    assert abs(model.intercept_ - b) < 1e-8
    scores = rbf_kernel(Xs, gamma=0.125) @ alpha + b
    assert relative(model.decision_function(X), scores) < 1e-8
    np.testing.assert_array_equal(model.predict(X), np.where(scores > 0, "up", "down"))


def test_multiclass_is_one_vs_rest_columns_of_one_system(data):
    X, y = data
    labels = np.digitize(y, np.quantile(y, [1 / 3, 2 / 3]))
    model = LSSVMClassifier(gamma=5.0).fit(X, labels)
    Xs = standardized(X)
    K = rbf_kernel(Xs, gamma=0.5 / 3)
    for k in range(3):
        b, alpha = bordered_solve(K, np.where(labels == k, 1.0, -1.0), 5.0)
        assert relative(model.dual_coef_[:, k], alpha) < 1e-8
        assert abs(model.intercept_[k] - b) < 1e-8
    scores = model.decision_function(X)
    np.testing.assert_array_equal(model.predict(X), np.argmax(scores, axis=1))


def test_multi_output_equals_separate_fits(data):
    X, y = data
    Y = np.column_stack([y, y**2, -3 * y + 1e3])
    joint = LSSVMRegressor(gamma=20.0).fit(X, Y)
    for j in range(3):
        single = LSSVMRegressor(gamma=20.0).fit(X, Y[:, j])
        assert relative(joint.dual_coef_[:, j], single.dual_coef_) < 1e-10
        assert relative(joint.predict(X)[:, j], single.predict(X)) < 1e-10


# ---------------------------------------------------------------- leave-one-out


def brute_force_loo(X: np.ndarray, Y: np.ndarray, **params) -> np.ndarray:
    out = np.empty_like(Y)
    for i in range(len(X)):
        keep = np.arange(len(X)) != i
        model = LSSVMRegressor(standardize=False, **params).fit(X[keep], Y[keep])
        out[i] = Y[i] - model.predict(X[i : i + 1])[0]
    return out


@pytest.mark.parametrize("kernel", ["rbf", "linear"])
@pytest.mark.parametrize("gamma", [0.05, 50.0])
def test_closed_form_loo_equals_refits(data, kernel, gamma):
    X, y = data
    Xs = standardized(X)[:35]
    y = y[:35]
    model = LSSVMRegressor(
        gamma=gamma, kernel=kernel, sigma=1.3, standardize=False, compute_loo=True
    ).fit(Xs, y)
    expected = brute_force_loo(Xs, y, gamma=gamma, kernel=kernel, sigma=1.3)
    assert relative(model.loo_residuals_, expected) < 1e-7


def test_loo_path_equals_refits(data):
    X, y = data
    Xs = standardized(X)[:30]
    y = y[:30]
    gammas = [1e-3, 1.0, 1e3]
    path = loo_path(rbf_kernel(Xs, gamma=0.5), y[:, None], gammas)
    for g, gamma in enumerate(gammas):
        expected = brute_force_loo(Xs, y, gamma=gamma, sigma=1.0)
        assert relative(path[g, :, 0], expected) < 1e-7


def test_loo_path_diagonal_equals_a_dense_inverse_at_larger_n():
    # n = 300 runs the sweep over k far enough for rounding to accumulate; the
    # reference is the bordered system's inverse, formed densely.
    rng = np.random.default_rng(3)
    X, Y = rng.standard_normal((300, 4)), rng.standard_normal((300, 2))
    K = rbf_kernel(X, gamma=0.25)
    for gamma in (1e-2, 10.0, 1e5):
        A = np.block(
            [[np.zeros((1, 1)), np.ones((1, 300))], [np.ones((300, 1)), K + np.eye(300) / gamma]]
        )
        A_inv = np.linalg.inv(A)
        sol = A_inv @ np.vstack([np.zeros((1, 2)), Y])
        expected = sol[1:] / np.diag(A_inv)[1:, None]
        assert relative(loo_path(K, Y, [gamma])[0], expected) < 1e-7


def test_loo_path_of_one_and_two_samples():
    K2 = np.array([[1.0, 0.5], [0.5, 1.0]])
    # two samples: leaving one out predicts the other's target through the bias alone
    np.testing.assert_allclose(loo_path(K2, np.array([[1.0], [3.0]]), [1.0])[0, :, 0], [-2.0, 2.0])
    with np.errstate(invalid="ignore"):
        assert loo_path(np.ones((1, 1)), np.ones((1, 1)), [1.0]).shape == (1, 1, 1)


def test_fixed_size_loo_equals_refits_of_the_primal_on_fixed_features(data):
    X, y = data
    Xs = standardized(X)[:40]
    y = y[:40]
    model = LSSVMRegressor(
        gamma=30.0, n_components=12, random_state=0, standardize=False, compute_loo=True
    )
    model.fit(Xs, y)
    # the model is linear in the landmark kernel features: refit that primal ridge by hand
    Z = rbf_kernel(Xs, model.X_fit_, gamma=0.5 / model.sigma_**2)
    expected = np.empty(len(y))
    # The primal ridge on Nystroem features F = Z N' (N the normalisation) with the same
    # landmarks: reconstruct N from K_mm = U S U', N = U S^-1/2 U' (sklearn's definition).
    K_mm = rbf_kernel(model.X_fit_, gamma=0.5 / model.sigma_**2)
    U, S, Vt = np.linalg.svd(K_mm)
    N = (U / np.sqrt(np.maximum(S, 1e-12))) @ Vt
    F = Z @ N.T
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        f_mean, y_mean = F[keep].mean(axis=0), y[keep].mean()
        Fc = F[keep] - f_mean
        w = np.linalg.solve(Fc.T @ Fc + np.eye(F.shape[1]) / 30.0, Fc.T @ (y[keep] - y_mean))
        expected[i] = y[i] - (F[i] @ w + y_mean - f_mean @ w)
    assert relative(model.loo_residuals_, expected) < 1e-7


def test_skipping_loo_leaves_the_model_unchanged(data):
    X, y = data
    for n_components in (None, 20):
        full = LSSVMRegressor(n_components=n_components, random_state=0, compute_loo=True)
        full.fit(X, y)
        lean = LSSVMRegressor(n_components=n_components, random_state=0, compute_loo=False)
        lean.fit(X, y)
        assert not hasattr(lean, "loo_residuals_")
        full.set_params(compute_loo=False).fit(X, y)
        assert not hasattr(full, "loo_residuals_")
        np.testing.assert_array_equal(lean.dual_coef_, full.dual_coef_)
        np.testing.assert_array_equal(lean.predict(X), full.predict(X))


# ---------------------------------------------------------------- selection


def test_regressor_cv_picks_the_brute_force_loo_optimum(data):
    X, y = data
    Xs = standardized(X)[:30]
    y = y[:30]
    gammas, sigmas = (0.1, 10.0, 1e3), (0.5, 2.0)
    cv = LSSVMRegressorCV(gammas=gammas, sigmas=sigmas, standardize=False).fit(Xs, y)
    scores = np.array(
        [[np.mean(brute_force_loo(Xs, y, gamma=g, sigma=s) ** 2) for g in gammas] for s in sigmas]
    )
    np.testing.assert_allclose(cv.loo_scores_, scores, rtol=1e-7)
    w, g = np.unravel_index(np.argmin(scores), scores.shape)
    assert (cv.gamma_, cv.sigma_) == (gammas[g], sigmas[w])
    refit = LSSVMRegressor(gamma=gammas[g], sigma=sigmas[w], standardize=False).fit(Xs, y)
    np.testing.assert_allclose(cv.predict(Xs), refit.predict(Xs), rtol=1e-12, atol=1e-12)


def test_regressor_cv_keeps_the_chosen_points_loo_residuals(data):
    X, y = data
    Y = np.column_stack([y, np.sin(y)])
    for target in (y, Y):
        cv = LSSVMRegressorCV(gammas=(0.1, 10.0, 1e3), sigmas=(0.7, 2.0)).fit(X, target)
        refit = LSSVMRegressor(gamma=cv.gamma_, sigma=cv.sigma_, compute_loo=True).fit(X, target)
        assert cv.loo_residuals_.shape == refit.loo_residuals_.shape
        assert relative(cv.loo_residuals_, refit.loo_residuals_) < 1e-9
        np.testing.assert_array_equal(cv.dual_coef_, refit.dual_coef_)


def test_widths_sharing_distances_get_the_kernels_of_kernel_matrix(data):
    X, _ = data
    from sklearn.metrics.pairwise import euclidean_distances

    D = euclidean_distances(X, squared=True)
    for sigma in (0.05, 1.0, 30.0):
        expected = kernel_matrix(X, X, "rbf", sigma=sigma)
        np.testing.assert_array_equal(rbf_from_squared_distances(D.copy(), sigma), expected)


@pytest.mark.parametrize("estimator", [LSSVMRegressor, LSSVMClassifier])
def test_fixed_size_selection_scores_equal_the_fixed_size_fits(data, estimator):
    X, y = data
    target = y if estimator is LSSVMRegressor else (y > np.median(y)).astype(int)
    gammas, sigmas = (0.1, 10.0, 1e4), (0.8, 2.5)
    selector = LSSVMRegressorCV if estimator is LSSVMRegressor else LSSVMClassifierCV
    cv = selector(gammas=gammas, sigmas=sigmas, n_components=15, random_state=3)
    cv.fit(X, target)
    expected = np.empty((len(sigmas), len(gammas)))
    for w, sigma in enumerate(sigmas):
        for g, gamma in enumerate(gammas):
            fit = estimator(
                gamma=gamma, sigma=sigma, n_components=15, random_state=3, compute_loo=True
            ).fit(X, target)
            if estimator is LSSVMRegressor:
                expected[w, g] = np.mean(fit.loo_residuals_**2)
            else:  # the leave-one-out decision is the coded target minus the residual
                coded = np.where(target == fit.classes_[1], 1.0, -1.0)
                expected[w, g] = np.mean(((coded - fit.loo_residuals_) > 0) != (coded > 0))
    np.testing.assert_allclose(cv.loo_scores_, expected, rtol=1e-7, atol=1e-12)
    chosen = estimator(
        gamma=cv.gamma_, sigma=cv.sigma_, n_components=15, random_state=3, compute_loo=True
    ).fit(X, target)
    np.testing.assert_array_equal(cv.predict(X), chosen.predict(X))
    assert relative(cv.loo_residuals_, chosen.loo_residuals_) < 1e-7


def test_fixed_size_selection_is_finite_on_duplicates_and_extreme_grids(data):
    X, y = data
    X2, y2 = np.vstack([X, X[:10]]), np.r_[y, y[:10]]
    cv = LSSVMRegressorCV(
        gammas=(1e-6, 1.0, 1e12), sigmas=(1e-3, 1.0, 1e3), n_components=20, random_state=0
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        cv.fit(X2, y2)
    assert not np.any(np.isnan(cv.loo_scores_))
    assert np.isfinite(cv.best_score_)
    assert np.all(np.isfinite(cv.predict(X)))


def test_classifier_cv_error_rates_equal_refits(data):
    X, y = data
    Xs = standardized(X)[:30]
    labels = (y[:30] > np.median(y[:30])).astype(int)
    gammas, sigmas = (0.01, 1.0, 100.0), (0.3, 3.0)
    cv = LSSVMClassifierCV(gammas=gammas, sigmas=sigmas, standardize=False).fit(Xs, labels)
    for w, s in enumerate(sigmas):
        for g, gamma in enumerate(gammas):
            wrong = 0
            for i in range(30):
                keep = np.arange(30) != i
                m = LSSVMClassifier(gamma=gamma, sigma=s, standardize=False)
                wrong += m.fit(Xs[keep], labels[keep]).predict(Xs[i : i + 1])[0] != labels[i]
            assert cv.loo_scores_[w, g] == pytest.approx(wrong / 30)
    assert cv.best_score_ == pytest.approx(cv.loo_scores_.min())


# ---------------------------------------------------------------- fixed size


def test_fixed_size_approaches_exact_solution():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 2))
    y = np.sin(X[:, 0]) + X[:, 1] ** 2
    X_new = rng.normal(size=(100, 2))
    exact = LSSVMRegressor(gamma=100.0, sigma=3.0).fit(X, y).predict(X_new)
    errors = []
    for m in (20, 100):
        approx = LSSVMRegressor(gamma=100.0, sigma=3.0, n_components=m, random_state=0)
        p = approx.fit(X, y).predict(X_new)
        errors.append(np.linalg.norm(p - exact) / np.linalg.norm(exact))
    assert errors[1] < errors[0] < 1e-2
    assert errors[1] < 1e-4


def test_fixed_size_with_as_many_components_as_samples_is_exact(data):
    X, y = data
    exact = LSSVMRegressor().fit(X, y)
    full = LSSVMRegressor(n_components=len(X)).fit(X, y)
    np.testing.assert_array_equal(exact.predict(X), full.predict(X))


# ---------------------------------------------------------------- stability


def test_duplicate_samples_give_the_exact_solution(data):
    X, y = data
    X2, y2 = np.vstack([X, X]), np.r_[y, y]
    model = LSSVMRegressor(gamma=10.0).fit(X2, y2)
    Xs = standardized(X2)
    _, alpha = bordered_solve(rbf_kernel(Xs, gamma=0.5 / 3), y2, 10.0)
    assert relative(model.dual_coef_, alpha) < 1e-8
    # duplicates share their weight equally
    np.testing.assert_allclose(model.dual_coef_[:60], model.dual_coef_[60:], rtol=1e-8)


def test_duplicates_at_huge_gamma_jitter_and_warn():
    X = np.repeat(np.arange(5.0)[:, None], 3, axis=0)
    y = np.repeat([0.0, 1.0, 0.5, 2.0, 1.0], 3)
    with pytest.warns(JitterWarning, match="not numerically positive definite"):
        model = LSSVMRegressor(gamma=1e18, sigma=0.5).fit(X, y)
    assert model.jitter_ > 0
    # the jittered ridge is tiny: the model still interpolates the (consistent) duplicates
    np.testing.assert_allclose(model.predict(X), y, atol=1e-6)


def test_single_sample():
    model = LSSVMRegressor().fit([[1.0, 2.0]], [3.5])
    assert model.dual_coef_.tolist() == [0.0]
    assert model.predict([[7.0, -1.0], [1.0, 2.0]]).tolist() == [3.5, 3.5]
    with pytest.raises(ValueError, match="at least 2 classes"):
        LSSVMClassifier().fit([[1.0, 2.0]], ["a"])


def test_constant_targets(data):
    X, _ = data
    model = LSSVMRegressor(gamma=1e6, compute_loo=True).fit(X, np.full(len(X), -4.25))
    np.testing.assert_array_equal(model.dual_coef_, 0.0)
    np.testing.assert_allclose(model.predict(X[:5] * 3), -4.25, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(model.loo_residuals_, 0.0)


@pytest.mark.parametrize("gamma", [1e-6, 1e-2, 1.0, 1e4, 1e8, 1e12])
def test_gamma_range_finite_and_limits(data, gamma):
    X, y = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        model = LSSVMRegressor(gamma=gamma, sigma=1.0, compute_loo=True).fit(X, y)
    fitted = model.predict(X)
    assert np.all(np.isfinite(fitted)) and np.all(np.isfinite(model.loo_residuals_))
    if gamma <= 1e-6:
        # all regularisation: the model is the mean
        np.testing.assert_allclose(fitted, y.mean(), atol=1e-4 * np.ptp(y))
    if gamma >= 1e8:
        # no regularisation: interpolation of the distinct samples
        np.testing.assert_allclose(fitted, y, atol=1e-5 * np.ptp(y))


@pytest.mark.parametrize("sigma", [1e-8, 1e-3, 1.0, 1e3, 1e8])
def test_kernel_width_range_finite_and_limits(data, sigma):
    X, y = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        model = LSSVMRegressor(gamma=10.0, sigma=sigma, compute_loo=True).fit(X, y)
    X_new = X + 0.37
    pred = model.predict(X_new)
    assert np.all(np.isfinite(pred)) and np.all(np.isfinite(model.loo_residuals_))
    if sigma <= 1e-3:
        # K = I: away from the samples only the bias is left, which is the mean here
        np.testing.assert_allclose(pred, y.mean(), rtol=1e-9)
    if sigma >= 1e8:
        # K = 11' (to rounding): every prediction is the same constant
        assert np.ptp(pred) < 1e-6 * np.ptp(y)


def test_huge_offsets_do_not_cost_accuracy(data):
    X, y = data
    base = LSSVMRegressor(gamma=100.0).fit(X, y)
    shifted = LSSVMRegressor(gamma=100.0).fit(X + 1e6, y + 1e6)
    X_new = X[:10] + 0.1
    np.testing.assert_allclose(shifted.predict(X_new + 1e6) - 1e6, base.predict(X_new), atol=1e-6)
    clf = LSSVMClassifier().fit(X + 1e6, y > 0)
    np.testing.assert_array_equal(clf.predict(X + 1e6), LSSVMClassifier().fit(X, y > 0).predict(X))


def test_tiny_and_huge_scales_are_equivalent(data):
    X, y = data
    base = LSSVMRegressor(gamma=10.0, kernel="poly").fit(X, y).predict(X)
    for scale in (1e-9, 1e9):
        model = LSSVMRegressor(gamma=10.0, kernel="poly").fit(X * scale, y * scale)
        np.testing.assert_allclose(model.predict(X * scale) / scale, base, rtol=1e-8, atol=1e-9)


def test_float32_input_is_computed_in_float64(data):
    X, y = data
    X32 = X.astype(np.float32)
    m32 = LSSVMRegressor().fit(X32, y.astype(np.float32))
    m64 = LSSVMRegressor().fit(X32.astype(np.float64), y.astype(np.float32).astype(np.float64))
    assert m32.predict(X32).dtype == np.float64
    np.testing.assert_array_equal(m32.predict(X32), m64.predict(X32.astype(np.float64)))


def test_indefinite_callable_kernel_is_refused(data):
    X, y = data

    def negative(a, b):
        return -float(np.dot(a, b)) - 5.0

    with pytest.raises(np.linalg.LinAlgError, match="not positive semi-definite"):
        LSSVMRegressor(kernel=negative, gamma=1e3).fit(X[:20], y[:20])


def test_non_finite_kernel_is_refused(data):
    X, y = data
    with pytest.raises(ValueError, match="non-finite"):
        LSSVMRegressor(kernel=lambda a, b: np.nan).fit(X[:5], y[:5])


def test_callable_kernel_matches_builtin(data):
    X, y = data

    def rbf(a, b, width):
        return float(np.exp(-np.sum((a - b) ** 2) / (2 * width**2)))

    custom = LSSVMRegressor(kernel=rbf, kernel_params={"width": 1.5}).fit(X[:25], y[:25])
    builtin = LSSVMRegressor(sigma=1.5).fit(X[:25], y[:25])
    np.testing.assert_allclose(custom.predict(X), builtin.predict(X), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"gamma": 0.0}, "gamma must be > 0"),
        ({"gamma": np.inf}, "gamma must be a finite"),
        ({"sigma": -1.0}, "sigma must be"),
        ({"kernel": "sigmoid"}, "kernel must be one of"),
        ({"n_components": 0}, "n_components must be"),
    ],
)
def test_bad_parameters_are_named(data, params, message):
    X, y = data
    with pytest.raises(ValueError, match=message):
        LSSVMRegressor(**params).fit(X, y)


def test_bad_grid_is_named(data):
    X, y = data
    with pytest.raises(ValueError, match="gammas must be"):
        LSSVMRegressorCV(gammas=(1.0, -2.0)).fit(X, y)
    with pytest.raises(ValueError, match="sigmas must be"):
        LSSVMClassifierCV(sigmas=()).fit(X, y > 0)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 25),
    log_gamma=st.floats(-4, 8),
)
def test_solution_satisfies_the_kkt_system(seed, n, log_gamma):
    """Property: sum(alpha) = 0 and (K + I/gamma) alpha + b = y, whatever the data."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2))
    y = rng.normal(size=n)
    gamma = 10.0**log_gamma
    model = LSSVMRegressor(gamma=gamma, sigma=1.0, standardize=False).fit(X, y)
    K = rbf_kernel(X, gamma=0.5)
    alpha = model.dual_coef_
    residual = (K + np.eye(n) / gamma) @ alpha + model.intercept_ - y
    scale = np.abs(K).sum(axis=1).max() * np.abs(alpha).max() + np.abs(y).max()
    assert abs(alpha.sum()) <= 1e-9 * max(np.abs(alpha).max(), 1e-300) * n
    assert np.max(np.abs(residual)) <= 1e-9 * scale


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_predictions_do_not_depend_on_sample_order(seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(20, 3))
    y = rng.normal(size=20)
    perm = rng.permutation(20)
    a = LSSVMRegressor(compute_loo=True).fit(X, y)
    b = LSSVMRegressor(compute_loo=True).fit(X[perm], y[perm])
    np.testing.assert_allclose(a.predict(X), b.predict(X), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.loo_residuals_[perm], b.loo_residuals_, rtol=1e-8, atol=1e-12)


# ---------------------------------------------------------------- scikit-learn contract


@parametrize_with_checks(
    [
        LSSVMRegressor(),
        LSSVMClassifier(),
        LSSVMRegressorCV(),
        LSSVMClassifierCV(),
        LSSVMRegressor(kernel="linear"),
        LSSVMClassifier(kernel="poly"),
        LSSVMRegressor(n_components=30, random_state=0),
        LSSVMClassifier(n_components=30, random_state=0),
        LSSVMRegressor(compute_loo=True),
        LSSVMRegressorCV(n_components=30, random_state=0),
        LSSVMClassifierCV(n_components=30, random_state=0),
    ]
)
def test_sklearn_estimator_contract(estimator, check):
    check(estimator)


def test_selection_is_finite_on_duplicates_and_extreme_grids(data):
    X, y = data
    X2, y2 = np.vstack([X, X[:10]]), np.r_[y, y[:10]]
    cv = LSSVMRegressorCV(gammas=(1e-6, 1.0, 1e12), sigmas=(1e-6, 1.0, 1e6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        cv.fit(X2, y2)
    assert np.all(np.isfinite(cv.loo_scores_))
    assert np.all(np.isfinite(cv.predict(X)))


@pytest.mark.parametrize("n_classes", [2, 3])
def test_grouped_cv_errors_are_those_of_refitting_every_fold(n_classes):
    from sklearn.model_selection import GroupKFold

    from gprwarn.lssvm.cv import grouped_cv_errors

    rng = np.random.default_rng(11)
    groups = np.repeat(np.arange(12), 10)
    # Groups with their own offset: what a grouped split must not let leak.
    X = rng.normal(size=(120, 3)) + rng.normal(scale=2.0, size=(12, 3))[groups]
    y = np.digitize(X[:, 0] + 0.5 * X[:, 1], [-1.0, 1.0][: n_classes - 1])
    gammas, sigmas = [0.1, 10.0, 1e3], [0.5, 2.0]
    got = grouped_cv_errors(X, y, groups, gammas=gammas, sigmas=sigmas, n_splits=4)
    expected = np.zeros_like(got)
    for w, sigma in enumerate(sigmas):
        for g, gamma in enumerate(gammas):
            for fit, held in GroupKFold(n_splits=4).split(X, y, groups):
                model = LSSVMClassifier(gamma=gamma, sigma=sigma).fit(X[fit], y[fit])
                expected[w, g] += np.sum(model.predict(X[held]) != y[held])
    assert np.array_equal(got, expected / len(y))
    assert got.min() < got.max()  # the grid matters: the check is not of a constant
