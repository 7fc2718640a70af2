# Driver's eye-gaze estimate from the wheelchair's webcam (RT-GENE-like), in the chair's base frame.
# yaw: rad, counter-clockwise positive, 0 = straight ahead; pitch: rad, positive up.
# valid is false (and yaw/pitch NaN, confidence 0) when the estimator lost the face.
std_msgs/Header header
float32 yaw
float32 pitch
float32 confidence
bool valid
