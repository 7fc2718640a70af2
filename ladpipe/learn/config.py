"""The sweep's parameters (the ``sweep:`` section of ``params.yaml``), validated in one place.

Every knob has a default, so an empty section runs the full grid. Unknown keys and bad values are collected
and reported together. The file is read by :func:`ladpipe.params.load_params` (:func:`sweep_params`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ladpipe.errors import UsageError
from ladpipe.learn.folds import FOLD_KINDS

if TYPE_CHECKING:
    from ladpipe.params import Params

__all__ = ["SweepParams", "params_from_mapping", "sweep_params"]

#: Settings that choose what runs or how the sweep ends, never what a cell computes (not in a cell's key).
_NOT_IN_RESULTS = ("reducers", "models", "allow_failed", "cap_check_rows")
#: In a cell's key only through its own model's final fit (:meth:`SweepParams.final_fit`): raising the ARD GP's cap
#: reruns only the ARD GP's cells, and how GPs condition only the GPs' cells.
_PER_MODEL = ("fit_max_train", "gp_condition_all", "gp_inducing", "gp_final_evals")


@dataclass(frozen=True)
class SweepParams:
    """Budget, folds and evaluation settings shared by every cell (equal budget: the same for all models)."""

    reducers: tuple[str, ...] | None = None   # None = every registered reducer
    models: tuple[str, ...] | None = None
    seed: int = 0
    folds: str = "block"                      # block (contiguous, grouped by session) | random (paper parity)
    n_folds: int = 3
    gap: int = 8                              # samples left out of training either side of a validation block
    trials: int = 8                           # Optuna TPE trials per cell: the budget that decides results
    # Time caps: safety nets that do not bind on the default grid (tuning there needs at most ~43 CPU s per cell and
    # 6 s per trial, since each fit's work is bounded: ModelSpec.tune_fixed); a cell where one binds may not
    # reproduce, and its table row says so (time_capped).
    seconds: float = 90.0                     # tuning CPU seconds per cell (ladpipe.learn.tuning.clock)
    trial_seconds: float = 15.0               # a trial past this (CPU s) after a fold is stopped (pruned)
    tune_max_train: int = 1500                # training rows per fold while tuning (validation stays whole)
    startup_trials: int = 3                   # TPE random start-up trials; pruning starts after them
    gp_evals: float = 20.0                    # GP fit cap, full-size evaluations (deterministic); iso needs 4-10
    gp_evals_ard: float = 8.0                 # the same for ARD GPs (binds: ~5 s CPU at 2,000 rows, any width)
    # GPs' final fit: its compute cap (full-size evaluations of its own rows), at least the tuning cap above. It makes
    # the shipped hyper-parameters converge (8 evaluations stop an ARD fit short; benchmarks/results/scaling.md); the
    # CV RMSE that selects cells comes from the tuning fits, so it never changes the selection.
    gp_final_evals: float = 20.0
    baseline_reducer: str = "SubSamp16"
    baseline_model: str = "GP-SE"
    bootstrap: int = 500                      # block-bootstrap resamples for the test RMSE interval
    block_seconds: float = 10.0               # bootstrap block length
    loco: bool = False                        # also leave-one-course-out over the training courses
    allow_failed: bool = False                # a failed cell fails the sweep (exit 1) unless this is true
    cap_check_rows: int = 8000                # rows of the refit that measures what a model's row cap costs
    # GPs' final fit: hyper-parameters on the cap's rows, then the posterior on every training row through those rows
    # as inducing points (ladpipe.learn.gp.GaussianProcess.condition); false: on the cap's rows only
    gp_condition_all: bool = True
    # With gp_condition_all: at most this many of the cap's rows as inducing points (None: all of them), so that the
    # hyper-parameters' 3,000 rows (or a larger fit_max_train) keep the artifact's size and the chair's tick
    gp_inducing: int | None = 2000
    # Per model, the rows of its final fit, overriding ModelSpec.max_train (an int, or None for every training row);
    # a lab with more data raises a cap the report says costs RMSE (ladpipe.learn.caps).
    fit_max_train: dict[str, int | None] = field(default_factory=dict)

    def fit_cap(self, model: str) -> int | None:
        """The rows ``model``'s final fit sees at most (None: every training row)."""
        from ladpipe.learn.models import MODELS

        return self.fit_max_train[model] if model in self.fit_max_train else MODELS[model].max_train

    def final_fit(self, model: str) -> dict[str, Any]:
        """What decides ``model``'s final fit besides the shared budget (in its cells' keys only): its row cap, and
        for a GP how its posterior conditions on the other rows."""
        from ladpipe.learn.models import MODELS

        out: dict[str, Any] = {"cap": self.fit_cap(model)}
        if MODELS[model].tuning == "marginal-likelihood":
            out.update(condition_all=self.gp_condition_all, inducing=self.gp_inducing,
                       evals=self.final_evals(model))
        return out

    def tune_evals(self, model: str) -> float:
        """A GP ``model``'s compute cap per tuning fit, in full-size evaluations."""
        return self.gp_evals_ard if "ARD" in model else self.gp_evals

    def final_evals(self, model: str) -> float:
        """A GP ``model``'s compute cap in its final fit: ``gp_final_evals``, or its tuning cap where that is more."""
        return max(self.tune_evals(model), self.gp_final_evals)

    def loco_cap(self, model: str) -> int:
        """The rows each leave-one-course-out fit of ``model`` sees at most: as in tuning, within its own cap."""
        return min(c for c in (self.fit_cap(model), self.tune_max_train) if c is not None)

    def scaled(self, factor: float) -> SweepParams:
        """The same settings with ``factor`` times the tuning budget (trials, seconds, GP evaluations)."""
        return replace(self, trials=max(1, round(self.trials * factor)), seconds=self.seconds * factor,
                       trial_seconds=self.trial_seconds * factor, gp_evals=self.gp_evals * factor,
                       gp_evals_ard=self.gp_evals_ard * factor)

    def budget_key(self) -> dict[str, Any]:
        """What a cell's result depends on (reducer/model lists and the failure policy excluded)."""
        doc = asdict(self)
        for key in (*_NOT_IN_RESULTS, *_PER_MODEL):
            doc.pop(key)
        return doc


def _names(value: Any, key: str, problems: list[str]) -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    problems.append(f"sweep.{key} must be null, a list of names or a comma-separated string")
    return None


def _caps(value: Any, problems: list[str]) -> dict[str, int | None]:
    """``fit_max_train``: a mapping of model name to a positive row count or null (every row)."""
    from ladpipe.learn.models import MODELS

    if value is None:
        return {}
    if not isinstance(value, dict):
        problems.append("sweep.fit_max_train must be a mapping of model name to rows (or null for every row)")
        return {}
    caps: dict[str, int | None] = {}
    for name, rows in value.items():
        if name not in MODELS:
            problems.append(f"sweep.fit_max_train names an unknown model {name!r} (one of {', '.join(MODELS)})")
        elif rows is not None and (isinstance(rows, bool) or not isinstance(rows, int) or rows < 1):
            problems.append(f"sweep.fit_max_train.{name} must be a positive row count or null, got {rows!r}")
        else:
            caps[str(name)] = rows
    return dict(sorted(caps.items()))


def sweep_params(settings: Params) -> SweepParams:
    """The ``sweep:`` section of ``params.yaml`` as read by :func:`ladpipe.params.load_params` (every knob has a
    default: an empty section runs the full grid)."""
    return params_from_mapping(settings.section("sweep"), settings.path)


def params_from_mapping(section: dict[str, Any], path: Path | None = None) -> SweepParams:
    """Validate a ``sweep:`` mapping into :class:`SweepParams`, reporting every problem at once."""
    known = {f.name: f for f in fields(SweepParams)}
    problems = [f"unknown key sweep.{k}" for k in section if k not in known]
    values: dict[str, Any] = {}
    for key, raw in section.items():
        if key not in known:
            continue
        if key in ("reducers", "models"):
            values[key] = _names(raw, key, problems)
            continue
        if key == "fit_max_train":
            values[key] = _caps(raw, problems)
            continue
        if key == "gp_inducing":
            if raw is not None and (isinstance(raw, bool) or not isinstance(raw, int) or raw < 1):
                problems.append(f"sweep.gp_inducing must be a positive row count or null, got {raw!r}")
            else:
                values[key] = raw
            continue
        default = getattr(SweepParams(), key)
        kind = type(default)
        if kind is bool:
            ok = isinstance(raw, bool)
        elif kind is float:
            ok = isinstance(raw, int | float) and not isinstance(raw, bool)
        else:
            ok = isinstance(raw, kind) and not isinstance(raw, bool)
        if not ok:
            problems.append(f"sweep.{key} must be a {kind.__name__}, got {raw!r}")
            continue
        if kind is float and not math.isfinite(raw):  # a cell's key (canonical JSON) holds finite numbers only
            problems.append(f"sweep.{key} must be a finite number, got {raw!r}")
            continue
        values[key] = float(raw) if kind is float else raw
    params = SweepParams(**values)
    if params.folds not in FOLD_KINDS:
        problems.append(f"sweep.folds must be one of {', '.join(FOLD_KINDS)}, got {params.folds!r}")
    for key in ("n_folds", "trials", "tune_max_train", "cap_check_rows"):
        if getattr(params, key) < (2 if key == "n_folds" else 1):
            problems.append(f"sweep.{key} is too small: {getattr(params, key)}")
    if params.seconds <= 0 or params.trial_seconds <= 0:
        problems.append("sweep.seconds and sweep.trial_seconds must be positive")
    if params.gp_evals < 1 or params.gp_evals_ard < 1 or params.gp_final_evals < 1:
        problems.append("sweep.gp_evals, sweep.gp_evals_ard and sweep.gp_final_evals must each be at least 1")
    if problems:
        raise UsageError("; ".join(problems), path=path, fix="see the sweep: section of params.yaml")
    return params
