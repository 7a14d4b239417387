# rinspipe_msgs/msg/ImuIncrement -- IMU increments of one sample (fixed size, 68-byte CDR body)
# Topics: /rins_a/imu, /rins_b/imu. Frame: IMU frame p, x right, y forward, z up.
int64 t_ns              # sensor time at the END of the interval, ns since the epoch of the declared time scale
uint64 seq              # sample counter, +1 per sample; gaps are reported by ingest
float64[3] dtheta_rad   # angle increment over (t_prev, t_ns], rad, IMU frame x/y/z
float64[3] dv_mps       # velocity (specific-force) increment over (t_prev, t_ns], m/s, IMU frame x/y/z
uint32 status           # bit0 IMU reports invalid data, bit1 gyro saturated, bit2 accel saturated
