# A lab's chair (examples/lab/make_recording.py writes such recordings): one front laser scanner mounted by
# /tf_static, a Joy joystick with the help button on it, a gaze direction vector, the remote expert's TwistStamped
# command on her own PC's clock, the base's safety state and bumper. Only this file maps it; the rest is the 2019
# protocol.
name: my-lab
version: 1
rate_hz: 4.0
clock: log_time
topics:
  scans: [/base_scan]
  tf_static: /tf_static
  user_cmd: {topic: /joy, lin: "axes[1] * 0.6", ang: "axes[0] * 0.8"}   # normalised axes -> m/s, rad/s
  gaze: {topic: /head/gaze_direction, yaw: "atan2(vector.y, vector.x)", valid: "isfinite(vector.x)"}
  help: {topic: /joy, value: "buttons[0] > 0"}
  assist_cmd: /teleop/cmd_vel                                          # TwistStamped: found by its type
  joint_cmd: /base/cmd_vel
  odom: /odom
remote_clock: [assist_cmd]
states: [help]
max_age_ms: {scans: 150, gaze: 500, user_cmd: 100, assist_cmd: 100, joint_cmd: 100, odom: 100, help: 1000}
alignment: {delay_ms: auto}
scan:
  beams: 360
  base_frame: base_link
features: [scan, gaze_yaw, user_lin, user_ang]
target: [assist_ang]
bypass: {assist_lin: user_lin}
filters:
  gaze: {max_age_ms: 150, min_confidence: 0.0}
split:
  key: course
  train: [A, B]
  test: [C]
  exclude_roles: [practice]
# Table II from the lab's trials (sessions with a condition): the base's own safety state and bumper.
trials:
  timeout_s: 360
  safety_stop: {topic: /base/safety_state, value: "data > 1"}   # std_msgs/UInt8: 2 while halted
  collision: /base/bumper
