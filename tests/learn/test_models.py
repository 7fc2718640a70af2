"""Models: estimator checks, each family learns a known function, and sample weights change the fit."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from ladpipe.learn.models import GRID_MODELS, MODELS, TEN_SECOND_LENGTHSCALE, make_model
from ladpipe.learn.space import Choice, Float, Int

NON_GP = [name for name, spec in MODELS.items() if spec.tuning != "marginal-likelihood"]
GP = [name for name, spec in MODELS.items() if spec.tuning == "marginal-likelihood"]


def _expected_failures(est: object) -> dict[str, str]:
    """The exceptions scikit-learn itself lists for these estimators (sklearn/utils/_test_common)."""
    name = type(est).__name__
    if name == "Ridge":
        return {"check_non_transformer_estimators_n_iter": "direct solvers set n_iter_ = None"}
    if name in ("SVR", "RandomForestRegressor"):
        why = "weights are not equivalent to repeated rows (libsvm rescales C; bootstrap draws rows)"
        return {"check_sample_weight_equivalence_on_dense_data": why,
                "check_sample_weight_equivalence_on_sparse_data": why}
    return {}


@parametrize_with_checks([make_model(name, {}, 0) for name in NON_GP], expected_failed_checks=_expected_failures)
def test_sklearn_contract(estimator: object, check: object) -> None:
    check(estimator)  # type: ignore[operator]


def test_registry_has_the_papers_eleven_columns() -> None:
    assert len(GRID_MODELS) == 11
    assert {"LR", "Lasso", "Ridge", "GP-SE", "GP-Matern32", "GP-Matern32-ARD", "SVR-Linear", "SVR-Gauss",
            "SVR-Poly", "RandomForest", "GradBoost"} == set(GRID_MODELS)
    assert set(MODELS) - set(GRID_MODELS) == {"GP-SE-ARD"}  # the 2016 reference model, outside the 2019 grid


def test_one_shot_reference_gp_is_se_ard_started_at_ten_seconds() -> None:
    est = make_model("GP-SE-ARD", {}, 3, n_targets=2)
    params = est.get_params()
    assert (params["kernel"], params["ard"], params["random_state"]) == ("rbf", True, 3)
    assert params["lengthscale_init"] == pytest.approx(np.sqrt(2.0)) == TEN_SECOND_LENGTHSCALE
    assert MODELS["GP-SE-ARD"].tuning == "marginal-likelihood" and MODELS["GP-SE-ARD"].multi_output


@pytest.mark.parametrize("name", list(MODELS))
def test_search_spaces_are_bounded(name: str) -> None:
    for p in MODELS[name].space.values():
        if isinstance(p, Float | Int):
            assert p.low < p.high and np.isfinite(p.high)
        else:
            assert isinstance(p, Choice) and p.values


def _task(n: int = 300, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, size=(n, 3))
    f = lambda Z: 1.5 * Z[:, 0] - 0.8 * Z[:, 1] + 0.3  # noqa: E731  linear, so every family can learn it
    Xt = rng.uniform(-1, 1, size=(200, 3))
    return X, f(X) + 0.05 * rng.normal(size=n), Xt, f(Xt)


@pytest.mark.parametrize("name", NON_GP + GP)
def test_each_family_learns_a_known_function(name: str) -> None:
    X, y, Xt, yt = _task()
    params = {"alpha": 1e-4} if name in ("Lasso", "Ridge") else {}
    if name == "SVR-Poly":
        params = {"degree": 2, "C": 10.0, "epsilon": 0.01}
    if name.startswith("SVR-"):
        params.setdefault("C", 10.0)
        params.setdefault("epsilon", 0.01)
    est = make_model(name, params, 0).fit(X, y, sample_weight=np.ones_like(y))
    rmse = float(np.sqrt(np.mean((est.predict(Xt) - yt) ** 2)))
    baseline = float(np.std(yt))
    assert rmse < 0.35 * baseline, f"{name}: rmse {rmse:.3f} vs std {baseline:.3f}"


@pytest.mark.parametrize("name", NON_GP)
def test_sample_weights_change_the_fit(name: str) -> None:
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(200, 2))
    # two regimes disagree on the target: the weights decide which one the model follows
    y = np.where(np.arange(200) % 2 == 0, 2.0 * X[:, 0], -2.0 * X[:, 0])
    w_even = np.where(np.arange(200) % 2 == 0, 10.0, 0.1)
    w_odd = 10.1 - w_even
    p_even = make_model(name, {}, 0).fit(X, y, sample_weight=w_even).predict(X)
    p_odd = make_model(name, {}, 0).fit(X, y, sample_weight=w_odd).predict(X)
    assert np.mean(np.abs(p_even - p_odd)) > 0.1


def test_multi_output_targets_are_wrapped() -> None:
    X, y, _, _ = _task(100)
    Y = np.column_stack([y, -y])
    est = make_model("SVR-Gauss", {"C": 10.0}, 0, n_targets=2).fit(X, Y)
    assert est.predict(X).shape == (100, 2)


def test_binned_boosting_raw_splits_match_code_splits(monkeypatch: pytest.MonkeyPatch) -> None:
    from ladpipe.learn.boosting import BinnedGradientBoosting

    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 4))
    X[:, 1] = np.round(X[:, 1])  # few distinct values: thresholds at midpoints
    y = np.sin(X[:, 0]) + X[:, 1] + 0.1 * rng.normal(size=400)
    Xt = np.vstack([rng.normal(size=(200, 4)), X[:50]])  # unseen rows and rows exactly on bin edges
    w = rng.random(400) + 0.5
    raw = BinnedGradientBoosting(max_iter=30).fit(X, y, sample_weight=w)
    monkeypatch.setattr(BinnedGradientBoosting, "_to_raw_thresholds", lambda self: None)
    coded = BinnedGradientBoosting(max_iter=30).fit(X, y, sample_weight=w)
    np.testing.assert_allclose(raw.predict(Xt), coded.booster_.predict(coded._codes(Xt)))
    assert type(raw.booster_).__name__ == "HistGradientBoostingRegressor"
