# The 2019 generalisation protocol (Schettino & Demiris, "Improving Generalisation in LAD", section III-B/C).
# Topic names are the simulator's; a lab with other names copies this file and edits `topics`.
name: generalisation-2019
version: 1
rate_hz: 4.0
clock: log_time            # log_time (recorder receive time) or header_stamp (per-message stamp, offsets corrected)
topics:
  scans: [/scan_front_left, /scan_front_right, /scan_back]
  tf_static: /tf_static
  gaze: /gaze
  user_cmd: /user/cmd_vel
  assist_cmd: /assist/cmd_vel
  help: /help_button
  joint_cmd: /cmd_vel
  odom: /odom
remote_clock: [assist_cmd] # stamped by the demonstrator's PC: offset and drift estimated and corrected (header_stamp)
states: [help]             # held until replaced (the driver's request for help)
# Every stream is sampled causally: the latest message at or before its sample time, at most this old (ms);
# never a later one (the rule the chair's runtime applies live, ladpipe.runtime.sampling).
max_age_ms:
  scans: 150
  gaze: 500                # an estimate older than this is "missing"; filters.gaze.max_age_ms decides "stale"
  user_cmd: 100
  assist_cmd: 100
  joint_cmd: 100
  odom: 100
  help: 1000               # for a state: the oldest sample still trusted
# The demonstrator reacts to what the chair sensed some time before: the target is taken at the tick, the
# features as of the target's sample time minus this delay. auto: estimated from the logs per demonstrator on the
# training courses (recorded in the dataset's info.json); or fix it, e.g. {delay_ms: 270}.
alignment: {delay_ms: auto}
scan:
  beams: 360
  base_frame: base_link
features: [scan, gaze_yaw, user_lin, user_ang]   # 360 + 1 + 1 + 1 = 363
target: [assist_ang]
bypass: {assist_lin: user_lin}                   # the driver's linear velocity goes straight to the chair
filters:
  gaze:
    max_age_ms: 150
    min_confidence: 0.5
split:
  key: course
  train: [A, B]
  test: [C]
  exclude_roles: [practice]
# Table II from recorded trials (sessions with a `condition`: nohelp, human, policy), measured from their logs.
# The simulator's recorder runs for the trial alone (it stops at the finish); a lab with a start signal or a finish
# region names them here (see README: Table II).
trials:
  start: first_motion      # or {topic: /trial/start}, or log_start
  finish: log_end          # or {topic: /trial/finish}, or {region: {x: 11.0, y: 11.0, radius: 0.5}} (odometry)
  timeout_s: 360           # a track recorded this long was stopped, not finished (the simulator's track timeout)
  safety_stop: /safety_stop    # std_msgs/Bool, true while the safety layer halts a moving command: rising edges
  collision: /bumper           # std_msgs/Bool, true while the footprint touches something: rising edges
  fallback: /policy/fallback   # the on-board policy's fallback reasons (std_msgs/String, "" when it predicted)
  # command: joint_cmd     # whose angular jerk (default: joint_cmd where the protocol has it, else user_cmd)
  bootstrap: 2000          # resamples for the improvements' 95 % intervals
  seed: 0
