# The vehicle and the world: PyFlyt QuadX (Crazyflie 2.x) in flight mode 5 inside pybullet.
physics_hz: 240
control_hz: 120          # PyFlyt's cascaded PID rate; one Aviary.step() is one control step
policy_hz: 30            # camera frames and commands per second
start_speed: 3.0         # m/s along the track at reset, so episodes do not begin with a hover
camera:
  width: 64
  height: 64
  fov_deg: 90.0
  near: 0.05
  far: 40.0
  forward_offset: 0.08   # m ahead of the body centre, so the drone's own arms are never drawn
command:                 # (vx, vy, vz, yaw_rate) in the yaw-aligned body frame; executed commands are clipped
  low: [-1.0, -3.0, -3.0, -1.0]
  high: [7.0, 3.0, 3.0, 1.0]
arena:
  half_width: 20.0       # m; leaving |x| or |y| beyond this is a crash
  max_height: 10.0
time_limit_s: 120.0      # episode truncated after this much simulated time
gate_timeout_s: 8.0      # the next gate counts as missed when not passed within this time
miss_radius: 3.0         # a plane crossing farther than this from a gate centre is no attempt at it
