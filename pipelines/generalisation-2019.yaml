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
states: [help]             # resampled nearest-previous; every other stream nearest within its tolerance
tolerance_ms:              # how far the nearest sample may lie from a grid tick
  scans: 150
  gaze: 500                # an estimate further than this is "missing"; filters.gaze.max_age_ms decides "stale"
  user_cmd: 100
  assist_cmd: 100
  joint_cmd: 100
  odom: 100
  help: 1000               # for a state: the oldest previous sample still trusted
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
