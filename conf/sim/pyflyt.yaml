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
controller:              # PyFlyt QuadX gains replacing its cf2x.yaml ones (null = PyFlyt's stock loop).
  ang_vel:               # Stock: vx and vy reach 63% of a step in 0.73-0.8 s (overshoot 14-18%);
    kp: [0.06, 0.06, 0.08]   # these: 0.23 s and 0.33 s (2-6%), see make bench (step_response).
  ang_pos:               # The paper's AirSim moveByVelocityBodyFrame follows a command almost
    kp: [12.0, 12.0, 2.0]    # at once; a lagging loop makes the expert's labels depend on a velocity
  lin_vel:               # the camera cannot see.
    kp: [0.9, 0.9]
    ki: [0.1, 0.1]
    kd: [0.02, 0.02]
    lim: [0.6, 0.6]      # max tilt commanded by the velocity loop, rad (stock 0.4)
command:                 # (vx, vy, vz, yaw_rate) in the yaw-aligned body frame; executed commands are clipped
  low: [-1.0, -3.0, -3.0, -1.0]
  high: [7.0, 3.0, 3.0, 1.0]
arena:
  half_width: 20.0       # m; leaving |x| or |y| beyond this is a crash
  max_height: 10.0
time_limit_s: 120.0      # episode truncated after this much simulated time
gate_timeout_s: 8.0      # the next gate counts as missed when not passed within this time
miss_radius: 3.0         # a plane crossing farther than this from a gate centre is no attempt at it
