# Every knob of `dvc repro`. Stage code receives these as arguments; `dvc exp run -S key=value` changes any of them.
protocol: generalisation-2019      # a name in pipelines/ (generalisation-2019 or one-shot-2016)

simulate:
  minutes: 10.0          # driving per training session
  seed: 0
  format: mcap           # mcap | bag | db3
  noise: 0.05            # demonstrator noise std (rad/s): the floor a perfect model would reach

dataset:
  help_weight: 2.0       # sample weight where the driver asked for help (others 1)

sweep:                   # owned by ladpipe.learn (ladpipe/learn/config.py documents every key)
  # null = every reducer / every model of the 2019 grid: the full 154-cell Table I (14 reducers x 11 models).
  # A subset for a quick look: `dvc exp run -S 'sweep.reducers=[SubSamp16]' -S 'sweep.models=[Ridge,GP-SE]'`.
  reducers: null
  models: null
  seed: 0
  folds: block           # block (contiguous per session, leak-free) | random (the 2019 paper's shuffled K-fold)
  n_folds: 3             # tuning fits see at most tune_max_train rows whatever the fold count, so 3 folds validate
                         # every training row once at 3/5 of 5 folds' cost (the CV RMSE pools every held-out row)
  gap: 8                 # samples (2 s at 4 Hz) left out of training either side of a validation block
  trials: 8              # equal budget: Optuna TPE trials per cell, the same for every model (each fit's work is
                         # bounded by counts: libsvm iterations, forest trees; ladpipe/learn/models.py); 8, not 12,
                         # keeps the full grid within the 10-minute `dvc repro` (the report states it)
  seconds: 90.0          # safety net, not the budget: tuning CPU s per cell (default grid needs <= ~43; one thread)
  trial_seconds: 15.0    # safety net: CPU s; a trial past this (checked after each fold) is stopped as pruned
                         # a cell where either cap bound may not reproduce: table column time_capped
  tune_max_train: 1500   # training rows per fold while tuning (validation folds stay whole)
  startup_trials: 3      # random TPE start-up trials; median pruning starts after them
  gp_evals: 20.0         # GP fits: compute cap in full-size evaluations (deterministic); isotropic fits use 4-10
  gp_evals_ard: 8.0      # ARD GP fits: the same cap, binding (about 4 s CPU at 2,000 rows whatever the width)
  gp_final_evals: 20.0   # GPs' final fit: its cap (at least the tuning one), so the shipped hyper-parameters converge;
                         # the CV RMSE that selects comes from tuning fits, so this never changes the selection
  baseline_reducer: SubSamp16   # the earlier work's combination, for the relative improvement
  baseline_model: GP-SE
  bootstrap: 500         # block-bootstrap resamples for the test RMSE interval
  block_seconds: 10.0    # bootstrap block length
  loco: false            # true: also score each cell leaving one training course out (loco_rmse; the test course
                         # stays out); a generalisation check that decides nothing, off to keep the grid in budget
  allow_failed: false    # a failed cell makes `ladpipe sweep` exit 1 (after writing the tables); true keeps the rest
  cap_check_rows: 8000   # what a capped model's row cap costs: its best cell refit on this many rows (all if fewer)
  gp_condition_all: true # GPs: hyper-parameters on the cap's rows, posterior on every row through them as inducing
                         # points (false: on the cap's rows only)
  gp_inducing: 2000      # at most this many of the cap's rows (GPs 3,000) as inducing points (null: all): better
                         # hyper-parameters from more rows at the artifact size and tick of 2,000 points
                         # the shipped cell: the lowest cv_rmse (training courses only), metrics.json `selected`
  fit_max_train: {}      # per model, the rows of its final fit: overrides the code's caps (GPs 3,000, SVRs and forest
                         # 3,000; null = every row), e.g. `dvc exp run -S '+sweep.fit_max_train.GP-Matern32-ARD=8000'`
                         # where the report says a cap costs RMSE; only that model's cells rerun

cluster:                 # where the sweep's cells run; results do not depend on it (not a sweep stage param)
  executor: local        # local (joblib, 2 cells at a time) | dask
  scheduler: null        # tcp://HOST:8786 for dask

closed_loop:
  repeats: 3             # runs of each test track per condition (no help, human help, machine help)

policy:                  # owned by ladpipe.artifacts
  name: assist-policy
  version: 0.1.0
  reducer: null          # null = the sweep's selected cell (lowest CV RMSE on the training courses)
  model: null
  max_std_share: 0.5     # the chair passes the driver's command through where the GP's std is above this share of
                         # its prior std (the data explain too little there: extrapolating); null = never

release:                 # `ladpipe release`: sign, record in DVC, tag <name>@vX.Y.Z, push
  key: null              # the lab's ed25519 private key, OUTSIDE the repository (or set LADPIPE_SIGNING_KEY)
