"""LS-SVM against scikit-learn's KernelRidge and SVR, and LOO selection against GridSearchCV.

Run::

    python benchmarks/bench_lssvm.py            # fits n = 100, 1000, 5000, 20000 (fixed-size
                                                # only); exact search n = 100 ... 2000,
                                                # fixed-size search n = 5000, 20000 (14 min)
    python benchmarks/bench_lssvm.py --quick    # fits n = 100, 1000; exact search up to
                                                # 1000, fixed-size search 5000 (5 min)
    python benchmarks/bench_lssvm.py --blas-threads 1   # on a machine shared with other jobs
    python benchmarks/bench_lssvm.py --exact-search-only 5000   # Table 2 at other sizes

Data: Friedman #1 (10 inputs, 5 informative, noise sd 1), test set of 2000
samples. Every model gets the same inputs (standardised on the training set)
and the same hyperparameters where they correspond: RBF width sigma
(``gamma_sklearn = 1 / (2 sigma^2)``), LS-SVM ``gamma`` = KernelRidge
``1/alpha`` = SVR ``C``; SVR's epsilon is 0.1 * sd(y). KernelRidge has no bias,
so it gets centred targets. Times are the best of 5 rounds (n <= 1000), 3
(n = 5000) or 1 (n = 20000), each round timing every model once.

Table 1: fit and predict time, test RMSE, and the time ratios to KernelRidge.
``lssvm`` is the default fit; ``lssvm+loo`` also computes the closed-form
leave-one-out residuals (``compute_loo=True``), the model is the same.
``fixed-m`` is the fixed-size LS-SVM on m Nystroem landmarks (m = 500, 2000); ``vs exact`` is
the relative RMS distance of its test predictions to the exact LS-SVM's
(not available at n = 20000, where the exact fit is not run).

On this 2-core machine shared with other jobs, OpenBLAS's threads fight the
other processes: an ``eigh`` of 1000 x 1000 takes 1.7-5 s with 2 threads and
0.33 s with 1 (load average 5). ``--blas-threads 1`` gives every model the
same single thread and far steadier figures.

Tables 2 and 3: hyperparameter search over the same (gamma, sigma) grid: the
closed-form leave-one-out selector ``LSSVMRegressorCV`` against
``GridSearchCV(LSSVMRegressor(), cv=5)``, time (best of the
same number of rounds for both), chosen hyperparameters and test RMSE of the
chosen model. Table 4: what the selectors spend per width, ``loo_path``
(tridiagonal reduction) against the same path through a full ``eigh`` (the
first version, kept here as the reference), and how far apart their residuals
are. Table 2 searches the selector's default grid (what
``LSSVMRegressorCV()`` searches: 17 gammas x 5 widths), Table 3 a smaller one
(11 x 5): the selector's cost is one reduction of K per width, the grid
search's 5 factorisations per grid point, so the ratio grows with the number
of gammas per width. Table 6 measures that growth at n = 1000 (5 to 33 gammas
over the same 1e-2..1e6, the default widths).

``cap`` (exact rows) is the GridSearchCV time over the time of the
tridiagonal reduction alone (``dsytrd`` + ``dorgqr``), once per width: the
ratio an exact LOO selector built on it could reach if everything after the
reduction were free.

Table 5: the same search for the fixed-size LS-SVM (m Nystroem landmarks, the
first ``--landmarks`` value) at n = 5000 (and 20000 without ``--quick``),
where the exact model is out of reach of either selector: ``LSSVMRegressorCV(
n_components=m)`` scores every grid point by the exact leave-one-out of the
fixed-size model's primal problem (landmarks held fixed), GridSearchCV
refits ``LSSVMRegressor(n_components=m)`` on each fold (landmarks drawn from
the fold). The two criteria differ in that one respect; the chosen models'
test RMSE shows what it costs.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np
import scipy.linalg
from sklearn.datasets import make_friedman1
from sklearn.kernel_ridge import KernelRidge
from sklearn.model_selection import GridSearchCV
from sklearn.svm import SVR
from threadpoolctl import threadpool_limits

from gprwarn.lssvm import LSSVMRegressor, LSSVMRegressorCV
from gprwarn.lssvm._base import default_sigma, kernel_matrix, loo_path
from gprwarn.lssvm.cv import DEFAULT_GAMMAS, DEFAULT_SIGMA_FACTORS

GAMMA, SIGMA = 100.0, 3.0
#: a smaller grid than the selector's default, to show how the ratio scales with it
SMALL_GAMMAS = tuple(float(g) for g in np.logspace(-1, 4, 11))
SMALL_SIGMAS = (1.0, 2.0, 3.0, 4.5, 7.0)


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def timed(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def data(n: int, seed: int = 0):
    X, y = make_friedman1(n_samples=n + 2000, n_features=10, noise=1.0, random_state=seed)
    X_train, y_train, X_test, y_test = X[:n], y[:n], X[n:], y[n:]
    mean, sd = X_train.mean(axis=0), X_train.std(axis=0)
    return (X_train - mean) / sd, y_train, (X_test - mean) / sd, y_test


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def fit_table(sizes: list[int], landmarks: list[int]) -> None:
    print(
        f"Table 1: fit / predict (2000 test samples); gamma={GAMMA:g}, sigma={SIGMA:g}; {load()}"
    )
    head = f"{'n':>6} {'model':<14} {'fit s':>9} {'predict s':>10} {'test RMSE':>10}"
    print(head + f" {'fit/KRR':>8} {'pred/KRR':>9} {'vs exact':>9}")
    rbf = 0.5 / SIGMA**2
    for n in sizes:
        X, y, Xt, yt = data(n)
        repeats = 5 if n <= 1000 else (3 if n <= 5000 else 1)
        exact = n <= 5000
        models: list[tuple[str, object, bool]] = []
        if exact:
            y_mean = y.mean()
            models += [
                ("KernelRidge", KernelRidge(alpha=1 / GAMMA, kernel="rbf", gamma=rbf), True),
                ("lssvm", LSSVMRegressor(gamma=GAMMA, sigma=SIGMA, standardize=False), False),
                (
                    "lssvm+loo",
                    LSSVMRegressor(gamma=GAMMA, sigma=SIGMA, standardize=False, compute_loo=True),
                    False,
                ),
            ]
        if exact:  # SVR's SMO at n = 20000 takes many minutes on this machine
            models.append(("SVR", SVR(C=GAMMA, gamma=rbf, epsilon=0.1 * y.std()), False))
        for m in sorted({min(k, n) for k in landmarks}):
            fixed = LSSVMRegressor(
                gamma=GAMMA, sigma=SIGMA, standardize=False, n_components=m, random_state=0
            )
            models.append((f"fixed-{m}", fixed, False))
        base_fit = base_pred = None
        exact_pred = None
        # Rounds over all models rather than repeats of one, so that a burst of load from
        # the machine's other jobs does not fall on one model only; best of the rounds.
        fit_t = {name: np.inf for name, _, _ in models}
        pred_t = dict(fit_t)
        preds: dict[str, np.ndarray] = {}
        for _ in range(repeats):
            for name, model, centred in models:
                target = y - y_mean if centred else y
                t, _ = timed(lambda m=model, X=X, t=target: m.fit(X, t), 1)
                fit_t[name] = min(fit_t[name], t)
                t, pred = timed(lambda m=model, Xt=Xt: m.predict(Xt), 1)
                pred_t[name] = min(pred_t[name], t)
                preds[name] = pred + y_mean if centred else pred
        for name, _, _ in models:
            t_fit, t_pred, pred = fit_t[name], pred_t[name], preds[name]
            if name == "KernelRidge":
                base_fit, base_pred = t_fit, t_pred
            if name == "lssvm":
                exact_pred = pred
            ratio_fit = f"{t_fit / base_fit:8.2f}" if base_fit else f"{'-':>8}"
            ratio_pred = f"{t_pred / base_pred:9.2f}" if base_pred else f"{'-':>9}"
            gap = "-"
            if name.startswith("fixed") and exact_pred is not None:
                gap = f"{rmse(pred, exact_pred) / np.sqrt(np.mean(exact_pred**2)):.1e}"
            print(
                f"{n:>6} {name:<14} {t_fit:9.4f} {t_pred:10.4f} {rmse(pred, yt):10.4f}"
                f" {ratio_fit} {ratio_pred} {gap:>9}"
            )
    print()


def search_table(
    title: str, sizes: list[int], gammas, sigmas, fixed_size: int | None = None
) -> None:
    grid = f"{len(gammas)} gammas {min(gammas):.0e}..{max(gammas):.0e} x {len(sigmas)} sigmas"
    model = f"fixed-size, m = {fixed_size}" if fixed_size else "exact"
    print(f"{title}: hyperparameter search over {grid}, {model} LS-SVM; {load()}")
    print(
        f"{'n':>6} {'selector':<22} {'time s':>9} {'ratio':>7} {'gamma':>9} {'sigma':>6}"
        f" {'test RMSE':>10} {'cap':>5}"
    )
    kwargs = {"standardize": False, "n_components": fixed_size, "random_state": 0}
    for n in sizes:
        X, y, Xt, yt = data(n, seed=1)
        repeats = 3 if n <= 500 else (2 if n <= 5000 else 1)  # the same for both selectors
        t_loo, cv = timed(
            lambda X=X, y=y: LSSVMRegressorCV(gammas=gammas, sigmas=sigmas, **kwargs).fit(X, y),
            repeats,
        )
        search = GridSearchCV(
            LSSVMRegressor(**kwargs),
            {"gamma": list(gammas), "sigma": list(sigmas)},
            cv=5,
            scoring="neg_mean_squared_error",
        )
        t_grid, _ = timed(lambda s=search, X=X, y=y: s.fit(X, y), repeats)
        best = search.best_params_
        rows = [
            ("LSSVMRegressorCV (LOO)", t_loo, cv.gamma_, cv.sigma_, cv.predict(Xt)),
            ("GridSearchCV 5-fold", t_grid, best["gamma"], best["sigma"], search.predict(Xt)),
        ]
        cap = "-"
        if not fixed_size:
            K = kernel_matrix(
                X, X, "rbf", sigma=sigmas[0], degree=3, coef0=1.0, kernel_params=None
            )
            t_reduce, _ = timed(lambda K=K: reduction(K), repeats)
            cap = f"{t_grid / (len(sigmas) * t_reduce):.1f}"
        for name, t, g, s, pred in rows:
            print(
                f"{n:>6} {name:<22} {t:9.3f} {t_grid / t:7.1f} {g:9.3g} {s:6.3g}"
                f" {rmse(pred, yt):10.4f} {cap if name.startswith('LSSVM') else '':>5}"
            )
    print()


def reduction(K: np.ndarray) -> None:
    """The reduction ``loo_path`` pays per width before anything else: ``dsytrd`` + ``dorgqr``."""
    lapack = scipy.linalg.lapack
    n = len(K)
    c, _, _, tau, _ = lapack.dsytrd(K, lower=1, lwork=int(lapack.dsytrd_lwork(n, lower=1)[0]))
    lapack.dorgqr(c[1:, :-1], tau, lwork=64 * n)


def eigh_loo_path(K: np.ndarray, Y: np.ndarray, gammas) -> np.ndarray:
    """The reference: the grid path through a full eigendecomposition (the first version)."""
    n = K.shape[0]
    s, V = scipy.linalg.eigh(K, driver="evd")
    s = np.maximum(s, n * np.finfo(np.float64).eps * max(float(s[-1]), np.finfo(np.float64).tiny))
    V2, Vt1, VtY = V**2, V.sum(axis=0), V.T @ Y
    out = np.empty((len(gammas), n, Y.shape[1]))
    for g, gamma in enumerate(gammas):
        d = 1.0 / (s + 1.0 / gamma)
        nu, v = V @ (d * Vt1), V @ (d[:, None] * VtY)
        alpha = v - np.outer(nu, v.sum(axis=0) / nu.sum())
        out[g] = alpha / (V2 @ d - nu**2 / nu.sum())[:, None]
    return out


def path_table(sizes: list[int]) -> None:
    print(f"Table 4: the grid path of one width, tridiagonal (loo_path) vs eigh; {load()}")
    print(
        f"{'n':>6} {'gammas':>6} {'eigh s':>9} {'loo_path s':>11} {'speed-up':>9}"
        f" {'max rel diff':>13}"
    )
    for n in sizes:
        X, y, _, _ = data(n, seed=2)
        K = kernel_matrix(X, X, "rbf", sigma=3.0, degree=3, coef0=1.0, kernel_params=None)
        Y = (y - y.mean())[:, None] / y.std()
        for gammas in (SMALL_GAMMAS, DEFAULT_GAMMAS):
            repeats = 5 if n <= 1000 else 2
            t_ref, ref = timed(lambda K=K, Y=Y, g=gammas: eigh_loo_path(K, Y, g), repeats)
            t_new, new = timed(lambda K=K, Y=Y, g=gammas: loo_path(K, Y, g), repeats)
            diff = np.abs(new - ref).max() / np.abs(ref).max()
            print(
                f"{n:>6} {len(gammas):>6} {t_ref:9.4f} {t_new:11.4f} {t_ref / t_new:9.2f}"
                f" {diff:13.1e}"
            )
    print()


def gamma_table(n: int, sigmas) -> None:
    """The ratio against the number of gammas per width: the selector pays once per width."""
    print(f"Table 6: search time against gammas per width, n = {n}, exact LS-SVM; {load()}")
    print(f"{'gammas':>6} {'LOO s':>8} {'GridSearchCV s':>15} {'ratio':>7}")
    X, y, _, _ = data(n, seed=1)
    for count in (5, 9, 17, 33):
        gammas = tuple(float(g) for g in np.logspace(-2, 6, count))
        t_loo, _ = timed(
            lambda g=gammas: LSSVMRegressorCV(gammas=g, sigmas=sigmas, standardize=False).fit(
                X, y
            ),
            2,
        )
        search = GridSearchCV(
            LSSVMRegressor(standardize=False),
            {"gamma": list(gammas), "sigma": list(sigmas)},
            cv=5,
            scoring="neg_mean_squared_error",
        )
        t_grid, _ = timed(lambda s=search: s.fit(X, y), 2)
        print(f"{count:>6} {t_loo:8.3f} {t_grid:15.3f} {t_grid / t_loo:7.1f}")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="n <= 1000 only")
    parser.add_argument(
        "--blas-threads",
        type=int,
        default=None,
        help="limit BLAS threads (threadpoolctl) for every model alike; default: BLAS's own",
    )
    parser.add_argument(
        "--landmarks", type=int, nargs="+", default=[500, 2000], help="fixed-size m values"
    )
    parser.add_argument(
        "--exact-search-only",
        type=int,
        nargs="+",
        metavar="N",
        help="print only Table 2 (the default grid, exact model) at these sizes",
    )
    args = parser.parse_args()
    warnings.simplefilter("error")  # a jitter or convergence warning would void the figures
    print(f"BLAS threads: {args.blas_threads or 'default'}")
    default_sigmas = tuple(default_sigma(10) * f for f in DEFAULT_SIGMA_FACTORS)
    with threadpool_limits(limits=args.blas_threads, user_api="blas"):
        if args.exact_search_only:  # n = 5000 takes about 15 minutes
            search_table("Table 2", args.exact_search_only, DEFAULT_GAMMAS, default_sigmas)
            return
        # The search tables' middle sizes show how the ratio falls as n grows: one
        # tridiagonal reduction per width against 5 x G Cholesky factorisations.
        search_sizes = [100, 250, 500, 1000]
        if args.quick:
            fit_table([100, 1000], args.landmarks)
        else:
            fit_table([100, 1000, 5000, 20000], args.landmarks)
        if not args.quick:
            search_sizes.append(2000)
        search_table("Table 2", search_sizes, DEFAULT_GAMMAS, default_sigmas)
        search_table("Table 3", search_sizes, SMALL_GAMMAS, SMALL_SIGMAS)
        path_table([100, 250, 500, 1000] if args.quick else [100, 250, 500, 1000, 2000])
        fixed_sizes = [5000] if args.quick else [5000, 20000]
        for m in args.landmarks[:1]:
            search_table("Table 5", fixed_sizes, DEFAULT_GAMMAS, default_sigmas, fixed_size=m)
        gamma_table(1000, default_sigmas)


if __name__ == "__main__":
    main()
