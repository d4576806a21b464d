"""LS-SVM model files: exact round trip, and every malformed file refused by name."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gprwarn.lssvm import (
    LSSVMClassifier,
    LSSVMClassifierCV,
    LSSVMRegressor,
    LSSVMRegressorCV,
    ModelFileError,
    load_model,
    save_model,
)

pytestmark = pytest.mark.usefixtures("single_threaded_blas")


rng = np.random.default_rng(11)
X = rng.normal(size=(40, 3)) + 1e6
Y = np.column_stack([np.sin(X[:, 0]), X[:, 1] - 1e6])
X_NEW = rng.normal(size=(25, 3)) + 1e6


def fitted_models() -> list:
    labels3 = np.array(["calm", "watch", "alarm"])[np.digitize(Y[:, 1], [-0.5, 0.5])]
    return [
        LSSVMRegressor(gamma=30.0, compute_loo=True).fit(X, Y[:, 0]),
        LSSVMRegressor(kernel="poly", degree=2).fit(X, Y),
        LSSVMRegressor(n_components=15, random_state=4, compute_loo=True).fit(X, Y[:, 0]),
        LSSVMRegressor(compute_loo=False).fit(X, Y),
        LSSVMClassifier(compute_loo=True).fit(X, Y[:, 0] > 0),
        LSSVMClassifier(kernel="linear").fit(X, labels3),
        LSSVMClassifier().fit(X, (Y[:, 1] > 0).astype(int) + 3),
        LSSVMRegressorCV(gammas=(1.0, 100.0), sigmas=(1.0, 2.0)).fit(X, Y),
        LSSVMRegressorCV(gammas=(1.0, 100.0), n_components=12, random_state=0).fit(X, Y[:, 0]),
        LSSVMClassifierCV(gammas=(1.0, 100.0)).fit(X, labels3),
    ]


@pytest.mark.parametrize("model", fitted_models(), ids=lambda m: type(m).__name__)
def test_round_trip_predicts_identically(tmp_path, model):
    path = tmp_path / "model.json"
    save_model(model, path)
    loaded = load_model(path)
    assert type(loaded) is type(model)
    np.testing.assert_array_equal(loaded.predict(X_NEW), model.predict(X_NEW))
    if hasattr(model, "decision_function"):
        np.testing.assert_array_equal(
            loaded.decision_function(X_NEW), model.decision_function(X_NEW)
        )
        np.testing.assert_array_equal(loaded.classes_, model.classes_)
    if model.get_params().get("compute_loo", True):
        np.testing.assert_array_equal(loaded.loo_residuals_, model.loo_residuals_)
    else:
        assert not hasattr(loaded, "loo_residuals_")
    # plain data: the file is JSON text, nothing else
    assert json.loads(path.read_text())["format"] == "gprwarn.lssvm"


def test_feature_names_survive(tmp_path):
    frame = pd.DataFrame(X, columns=["h1_len", "h1_sum", "n_h1"])
    model = LSSVMRegressor().fit(frame, Y[:, 0])
    save_model(model, tmp_path / "m.json")
    loaded = load_model(tmp_path / "m.json")
    assert list(loaded.feature_names_in_) == ["h1_len", "h1_sum", "n_h1"]
    np.testing.assert_array_equal(loaded.predict(frame), model.predict(frame))


def test_params_round_trip(tmp_path):
    model = LSSVMClassifier(gamma=3.5, kernel="poly", degree=4, coef0=2.0).fit(X, Y[:, 0] > 0)
    save_model(model, tmp_path / "m.json")
    assert load_model(tmp_path / "m.json").get_params() == model.get_params()


# ---------------------------------------------------------------- refusals


@pytest.fixture
def saved(tmp_path) -> tuple[Path, dict]:
    path = tmp_path / "model.json"
    save_model(LSSVMClassifier().fit(X, Y[:, 0] > 0), path)
    return path, json.loads(path.read_text())


def rewrite(path: Path, document: dict, *, rehash: bool) -> None:
    """Write a document; with ``rehash``, as a writer that computes a valid checksum would."""
    if rehash:
        keys = ("format", "format_version", "estimator", "params", "fitted")
        body = {k: document[k] for k in keys if k in document}
        canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
        document["checksum"] = "sha256:" + hashlib.sha256(canonical.encode()).hexdigest()
    path.write_text(json.dumps(document))


def refusal(path: Path) -> ModelFileError:
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert str(path) in str(info.value)
    return info.value


@pytest.mark.parametrize("cut", [0.0, 0.1, 0.5, 0.99])
def test_truncated_file_is_refused(saved, cut):
    path, _ = saved
    text = path.read_text()
    path.write_text(text[: int(len(text) * cut)])
    error = refusal(path)
    assert error.field == "(file)" and "not valid JSON" in error.rule


def test_edited_coefficient_is_refused_by_checksum(saved):
    path, document = saved
    document["fitted"]["dual_coef_"][3] += 1e-9
    rewrite(path, document, rehash=False)
    error = refusal(path)
    assert error.field == "checksum"


def test_missing_file_is_refused(tmp_path):
    error = refusal(tmp_path / "absent.json")
    assert error.field == "(file)" and "cannot be read" in error.rule


@pytest.mark.parametrize(
    ("edit", "field", "rule"),
    [
        (lambda d: d.update(format="pickle"), "format", "must be 'gprwarn.lssvm'"),
        (lambda d: d.update(format_version=2), "format_version", "reads version 1"),
        (lambda d: d.update(format_version="1"), "format_version", "integer"),
        (lambda d: d.pop("fitted"), "fitted", "missing"),
        (lambda d: d.update(estimator="os.system"), "estimator", "must be one of"),
        (lambda d: d["params"].update(kernel="sigmoid"), "params.kernel", "must be one of"),
        (lambda d: d["params"].pop("gamma"), "params", "exactly the keys"),
        (lambda d: d["params"].update(gamma=-1.0), "params", "gamma must be > 0"),
        (lambda d: d["fitted"].pop("x_scale_"), "fitted.x_scale_", "missing"),
        (lambda d: d["fitted"]["X_fit_"].pop(), "fitted.dual_coef_", "rows"),
        (lambda d: d["fitted"]["X_fit_"][0].pop(), "fitted.X_fit_", "rectangular"),
        (lambda d: d["fitted"].update(x_mean_=[0.0]), "fitted.x_mean_", "shape (3,)"),
        (lambda d: d["fitted"].update(n_features_in_=0), "fitted.n_features_in_", "positive"),
        (lambda d: d["fitted"].update(dual_coef_="abc"), "fitted.dual_coef_", "numbers"),
        (lambda d: d["fitted"].update(intercept_=[1.0, 2.0]), "fitted.intercept_", "number"),
        (lambda d: d["fitted"].update(classes_=[True]), "fitted.classes_", ">= 2 classes"),
        (lambda d: d["fitted"].update(classes_=[1, "a"]), "fitted.classes_", "one JSON type"),
        (lambda d: d["fitted"].update(sigma_=0.0), "fitted.sigma_", "> 0"),
        (lambda d: d["fitted"].update(evil_="x"), "fitted.evil_", "not a fitted attribute"),
    ],
)
def test_malformed_file_is_refused_by_field(saved, edit, field, rule):
    path, document = saved
    edit(document)
    rewrite(path, document, rehash=True)
    error = refusal(path)
    assert error.field == field
    assert rule in error.rule


def test_nan_in_file_is_refused(saved):
    path, _ = saved
    text = path.read_text().replace('"intercept_":', '"intercept_":NaN,"x":', 1)
    path.write_text(text)
    error = refusal(path)
    assert error.field == "fitted" and "non-finite" in error.rule


# ---------------------------------------------------------------- saving


def test_callable_kernel_and_unfitted_models_are_not_saved(tmp_path):
    def k(a, b):
        return float(a @ b)

    with pytest.raises(TypeError, match="callable kernel"):
        save_model(LSSVMRegressor(kernel=k).fit(X[:5], Y[:5, 0]), tmp_path / "a.json")
    with pytest.raises(ValueError, match="not fitted"):
        save_model(LSSVMRegressor(), tmp_path / "b.json")
    with pytest.raises(TypeError, match="gprwarn LS-SVM estimators only"):
        save_model(object(), tmp_path / "c.json")
    assert list(tmp_path.iterdir()) == []


def test_failed_save_keeps_the_previous_file(tmp_path):
    path = tmp_path / "model.json"
    good = LSSVMRegressor().fit(X, Y[:, 0])
    save_model(good, path)
    before = path.read_text()
    broken = LSSVMRegressor().fit(X, Y[:, 0])
    broken.extra_ = object()  # not plain data
    with pytest.raises(ValueError, match="not plain finite data"):
        save_model(broken, path)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["model.json"]
