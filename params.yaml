# Every knob of `dvc repro`. Stage code receives these as arguments; `dvc exp run -S key=value` changes any of them.
protocol: generalisation-2019      # a name in pipelines/ (generalisation-2019 or one-shot-2016)

simulate:
  minutes: 10.0          # driving per training session
  seed: 0
  format: mcap           # mcap | bag | db3
  noise: null            # demonstrator noise std (rad/s); null = the simulator's default

dataset:
  help_weight: 2.0       # sample weight where the driver asked for help (others 1)
  split: course          # course (protocol train/test) | loco (leave one course out)

sweep:                   # owned by ladpipe.learn (see its docs)
  reducers: null         # null = all; or a list of names
  models: null
  seed: 0

policy:                  # owned by ladpipe.artifacts
  name: assist-policy
  version: 0.1.0
  reducer: null          # null = the sweep's best cell
  model: null
