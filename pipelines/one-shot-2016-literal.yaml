# The 2016 one-shot protocol, LITERAL variant: features and target at the same tick, as the paper did.
# The joint command then carries the assistant's own command (the target): the report flags it. Prefer
# one-shot-2016 (features from before the assistant reacted).
# The 2016 one-shot protocol (Kucukyilmaz & Demiris, "One-shot Assistance Estimation from Expert Demonstrations
# for a Shared Control Wheelchair System", sections III-B and V). Topic names are the simulator's
# (`ladpipe simulate --protocol one-shot-2016`); the 2016 chair has no gaze estimator and no help button.
name: one-shot-2016-literal
version: 1
rate_hz: 20.0              # "Sensor data were collected at 20 Hz"
clock: log_time
topics:
  scans: [/scan_front_left, /scan_front_right, /scan_back]
  tf_static: /tf_static
  user_cmd: /user/cmd_vel        # the user's haptic interaction point (HIP 1) as a velocity command
  assist_cmd: /assist/cmd_vel    # the assistant's (HIP 2), stamped by her remote PC
  joint_cmd: /cmd_vel            # the negotiated point's command after the safety layer: what moves the chair
  odom: /odom
remote_clock: [assist_cmd]
states: []                 # no help button: every stream is continuous
max_age_ms:                # the latest sample at or before its sample time, at most this old (ms)
  scans: 150
  user_cmd: 50
  assist_cmd: 50
  joint_cmd: 50
  odom: 50
scan:
  beams: 360
  directions: 15           # "laser scan readings in 15 directions": 24-degree sectors, nearest return each
  base_frame: base_link
# joint velocity command, laser readings in 15 directions, minimum obstacle distance, the user's command
features: [joint_lin, joint_ang, scan, min_range, user_lin, user_ang]
target: [assist_lin, assist_ang]   # the assistant's linear and angular velocity: two outputs, no bypass
# The joint command is negotiated from the assistant's own command at the same instant: it carries the target.
# With the alignment below it enters from before the assistant reacted (one-shot-2016-literal keeps the paper's
# same-tick variant, which the report flags).
target_derived: [joint_cmd]
alignment: {delay_ms: 0}       # the paper's same-tick pairing
split:
  key: lap
  exclude_roles: []
  practice_laps: [1]               # discarded
  train_laps: [2]                  # the one-shot demonstration
  test_laps: [3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
# Table II from the test laps (sessions with a `condition`), measured from their logs (see README: Table II).
trials:
  timeout_s: 120               # a lap recorded this long was stopped, not finished (the simulator's lap timeout)
  safety_stop: /safety_stop
  collision: /bumper
  fallback: /policy/fallback
