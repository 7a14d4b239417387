# rinspipe_msgs/msg/NavState -- position fix with optional velocity and attitude (fixed size, 112-byte CDR body)
# Topics: /reference/position (GNSS or survey reference), /truth/nav (simulated truth of the ship reference point).
int64 t_ns                # time of validity, ns since the epoch of the declared time scale
uint64 seq                # fix counter
float64 lat_deg           # geodetic latitude, WGS-84, deg
float64 lon_deg           # longitude, WGS-84, deg
float64 height_m          # ellipsoidal height, m
float64[3] v_enu_mps      # velocity east, north, up, m/s; valid when status bit0 is set
float64 roll_deg          # roll, deg, right wing down positive (rotation about body y, forward); valid when bit1
float64 pitch_deg         # pitch, deg, nose up positive (rotation about body x, right); valid when bit1
float64 heading_deg       # heading, deg, clockwise from true north, [0, 360); valid when bit1
float64 horizontal_std_m  # 1-sigma horizontal position uncertainty, m; valid when bit2
float64 vertical_std_m    # 1-sigma vertical position uncertainty, m; valid when bit2
uint32 quality            # 0 unknown/invalid, 1 autonomous GNSS, 2 differential, 4 RTK fixed, 5 RTK float, 6 dead reckoning, 7 manual/survey, 8 simulated truth
uint32 status             # bit0 velocity valid, bit1 attitude valid, bit2 std valid
