# rinspipe_msgs/msg/TurntableAngle -- turntable encoder sample (fixed size, 44-byte CDR body)
# Topics: /rins_a/turntable, /rins_b/turntable. Angle of the IMU frame about the body z axis.
int64 t_ns                  # sensor time, ns since the epoch of the declared time scale
uint64 seq                  # sample counter, +1 per sample
float64 angle_rad           # encoder angle, rad, continuous (not wrapped), positive counter-clockwise seen from above (about +z up)
float64 rate_radps          # measured turntable rate, rad/s; valid when status bit2 is set
float64 commanded_angle_rad # commanded stop position, rad; valid when status bit3 is set
uint32 status               # bit0 moving, bit1 stopped (settled), bit2 rate valid, bit3 commanded angle valid
