# The LAD pipeline: simulated (or real) logs -> Parquet -> grid -> dataset -> sweep -> policy -> report.
# Each stage lists its own code and its params by dotted key. Run with `dvc repro`; never two at once.
stages:
  simulate:
    cmd: ladpipe simulate data/raw --minutes ${simulate.minutes} --seed ${simulate.seed} --format ${simulate.format}
      --noise ${simulate.noise} --protocol ${protocol}
    deps:
      - ladpipe/sim
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/sessions.py
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
    params:
      - protocol
      - simulate.minutes
      - simulate.seed
      - simulate.format
      - simulate.noise
    outs:
      - data/raw
  ingest:
    cmd: ladpipe ingest data/raw/sessions.yaml --out data/ingested --no-progress --protocol ${protocol}
    deps:
      - data/raw
      - ladpipe/ingest
      - pipelines
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/io.py
      - ladpipe/protocol.py
      - ladpipe/topics.py
      - ladpipe/sessions.py
      - ladpipe/yamlfile.py
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
    params:
      - protocol
    outs:
      - data/ingested
  sync:
    cmd: ladpipe sync --ingested data/ingested --out data/synced --protocol ${protocol}
    deps:
      - data/ingested
      - ladpipe/sync
      - pipelines
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/protocol.py
      - ladpipe/sessions.py
      - ladpipe/ingest/__init__.py
      - ladpipe/ingest/keys.py
      - ladpipe/topics.py
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - ladpipe/dataset
      - ladpipe/sim
    params:
      - protocol
    outs:
      - data/synced
  dataset:
    cmd: ladpipe dataset --synced data/synced --out data/dataset --protocol ${protocol}
      --help-weight ${dataset.help_weight}
    deps:
      - data/synced
      - ladpipe/dataset
      - pipelines
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/protocol.py
      - ladpipe/sessions.py
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - ladpipe/sync
      - ladpipe/ingest/__init__.py
      - ladpipe/ingest/keys.py
      - ladpipe/topics.py
      - ladpipe/sim
    params:
      - protocol
      - dataset.help_weight
    outs:
      - data/dataset
  sweep:
    cmd: ladpipe sweep --dataset data/dataset --out reports/sweep --params params.yaml
    deps:
      - data/dataset
      - ladpipe/learn
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/params.py
      - ladpipe/protocol.py
      - ladpipe/sessions.py
      - ladpipe/dataset
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - pipelines
      - ladpipe/sync
      - ladpipe/ingest/__init__.py
      - ladpipe/ingest/keys.py
      - ladpipe/topics.py
      - ladpipe/sim
    params:
      - sweep
    outs:
      - reports/sweep/cells:
          persist: true   # cells are cached by content: a rerun redoes only what changed, and resumes
      - reports/sweep/table.csv
      - reports/sweep/table.json
    metrics:
      - reports/sweep/metrics.json:
          cache: false
  policy:
    cmd: ladpipe train --dataset data/dataset --out models/assist-policy --params params.yaml --sweep-dir reports/sweep
      --protocol ${protocol}
    deps:
      - data/dataset
      - reports/sweep/metrics.json
      - ladpipe/learn
      - ladpipe/artifacts
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/params.py
      - ladpipe/protocol.py
      - ladpipe/sessions.py
      - ladpipe/dataset
      - ladpipe/sim
      - pipelines
      - ladpipe/sync
      - ladpipe/ingest/__init__.py
      - ladpipe/ingest/keys.py
      - ladpipe/topics.py
    params:
      - protocol
      - policy
      - sweep             # the final fit's settings (row caps, the GPs' evaluations and inducing points)
    outs:
      - models/assist-policy
  closed_loop:
    # Table II's machine-help column: the policy drives the test tracks through ladpipe.runtime, as on the chair
    cmd: ladpipe simulate data/closed_loop --policy models/assist-policy --tests-only
      --repeats ${closed_loop.repeats} --seed ${simulate.seed} --format mcap --protocol ${protocol}
    deps:
      - models/assist-policy
      - ladpipe/sim
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/sessions.py
    params:
      - protocol
      - simulate.seed
      - closed_loop.repeats
    outs:
      - data/closed_loop
  report:
    cmd: ladpipe report --out reports/site --params params.yaml --metrics reports/report.json
    deps:
      - data/raw/sessions.yaml
      - data/closed_loop
      - data/dataset
      - data/ingested        # provenance and the delivery latencies
      - data/synced          # the course maps' poses and the sample-age distributions
      - reports/sweep/table.json
      - models/assist-policy
      - ladpipe/report
      - ladpipe/__init__.py
      - ladpipe/errors.py
      - ladpipe/yamlfile.py
      - ladpipe/io.py
      - ladpipe/params.py
      - ladpipe/protocol.py
      - ladpipe/topics.py
      - ladpipe/sessions.py
      - ladpipe/dataset
      - ladpipe/runtime
      - ladpipe/blas.py
      - ladpipe/arrays.py
      - ladpipe/sim
      - pipelines
      - ladpipe/sync
      - ladpipe/ingest       # the trials' logs are read through the ingest front door
      - ladpipe/trials
    outs:
      - reports/site
    metrics:
      - reports/report.json:
          cache: false

plots:
  - reports/site/plots/track_track1.json:
      x: t_s
      y: [demonstrated, selected, baseline]
      title: "Test track 1: demonstrated vs predicted assistance (Figure 3)"
      x_label: "time since the track's first tick (s)"
      y_label: "assistance, angular velocity (rad/s)"
  - reports/site/plots/track_track2.json:
      x: t_s
      y: [demonstrated, selected, baseline]
      title: "Test track 2: demonstrated vs predicted assistance (Figure 3)"
      x_label: "time since the track's first tick (s)"
      y_label: "assistance, angular velocity (rad/s)"

artifacts:
  assist-policy:
    path: models/assist-policy
    type: model
    desc: Learned assistance policy for the smart wheelchair (ladpipe runtime artifact)
    labels:
      - lad
      - wheelchair
