# Privileged expert: pure pursuit along a Hermite spline through the gate centres, tangent to
# each gate's normal.
speed: 4.0               # cruise speed, m/s
lookahead_s: 0.4         # lookahead distance = max(min_lookahead, speed * lookahead_s)
min_lookahead: 1.0
tangent_scale: 1.0       # spline tangent length as a fraction of the gate-to-gate distance
path_step: 0.05          # spline sampling, m
yaw_gain: 2.0            # yaw_rate = yaw_gain * heading error to the lookahead point
height_gain: 2.0         # vz correction per metre of height error
cross_track_gain: 2.0    # horizontal velocity correction per metre off the line
response_lag_s: 0.0      # position prediction for a lagging velocity loop; 0 with the tuned sim.controller,
                         # so the labels depend on the position the camera sees, not on the velocity
lateral_accel: 2.5       # m/s^2: slow down in bends so the PID velocity loop can follow
brake_accel: 3.0         # m/s^2
myopic: false            # true: the lookahead stops at the next gate (labels depend on the visible gate only)
