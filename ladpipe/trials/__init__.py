"""Table II from recorded trials, real or simulated: per-trial figures from the logs, then per track and
condition their mean and spread and the improvement over no help (``ladpipe trials``, the report's Table II)."""

from ladpipe.trials.measure import TrialFigures, command_role, measure_trial
from ladpipe.trials.table import FIGURES, TrialsTable, cross_check, improvement, read_trials, trials_table

__all__ = [
    "FIGURES",
    "TrialFigures",
    "TrialsTable",
    "command_role",
    "cross_check",
    "improvement",
    "measure_trial",
    "read_trials",
    "trials_table",
]
