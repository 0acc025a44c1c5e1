sim:
  physics_hz: 240
  control_hz: 120
  policy_hz: 30
  start_speed: 3.0
  camera:
    width: 64
    height: 64
    fov_deg: 90.0
    near: 0.05
    far: 40.0
    forward_offset: 0.08
  controller:
    ang_vel:
      kp:
      - 0.06
      - 0.06
      - 0.08
    ang_pos:
      kp:
      - 12.0
      - 12.0
      - 2.0
    lin_vel:
      kp:
      - 0.9
      - 0.9
      ki:
      - 0.1
      - 0.1
      kd:
      - 0.02
      - 0.02
      lim:
      - 0.6
      - 0.6
  command:
    low:
    - -1.0
    - -3.0
    - -3.0
    - -1.0
    high:
    - 7.0
    - 3.0
    - 3.0
    - 1.0
  arena:
    half_width: 20.0
    max_height: 10.0
  time_limit_s: 120.0
  gate_timeout_s: 8.0
  miss_radius: 3.0
track:
  num_gates: 8
  radius: 8.0
  height: 2.0
  radius_noise: 0.0
  height_noise: 0.0
  laps: 4
  seed: 0
  gate:
    opening: 1.2
    bar: 0.15
    color:
    - 1.0
    - 0.35
    - 0.0
    - 1.0
  levels:
  - - 0.0
    - 0.0
  - - 1.0
    - 2.0
  - - 1.5
    - 2.5
expert:
  speed: 4.0
  lookahead_s: 0.4
  min_lookahead: 1.0
  tangent_scale: 1.0
  path_step: 0.05
  yaw_gain: 2.0
  height_gain: 2.0
  cross_track_gain: 2.0
  response_lag_s: 0.0
  lateral_accel: 2.5
  brake_accel: 3.0
  myopic: false
collect:
  seed: 0
  workers: 2
  perception:
    images: 60000
    shard_size: 500
    distance:
    - 0.5
    - 8.0
    bearing_deg: 60.0
    height:
    - -1.5
    - 1.5
    roll_pitch_deg: 18.0
    in_view: 0.85
    radius_noise: 1.5
    height_noise: 2.5
  policy:
    images: 40000
    laps: 2
    radius_noise: 1.0
    height_noise: 2.0
    perturbation:
      sigma:
      - 0.6
      - 0.6
      - 0.3
      - 0.25
      tau_s: 0.5
      on_fraction: 0.5
      burst_s: 1.0
  heldout:
    images: 4000
    levels:
    - - 1.0
      - 2.0
    - - 1.5
      - 2.5
fly:
  pilot: expert
  tracks: 3
  seed: 1000
  plot: null
vae:
  latent_dim: 10
  decoder: light
  gate_head: unconstrained
  beta: 0.005
  gate_weight: 1.0
  decode_attitude: true
  lr: 0.001
  lr_schedule: cosine
  batch_size: 64
  epochs: 12
  flight_frames: true
  val_fraction: 0.1
  seed: 2
  precision: auto
  channels_last: true
  num_workers: 0
  distance_bands_m:
  - 0.0
  - 1.0
  - 2.0
  - 4.0
  - 6.0
  - 20.0
  tracker:
    take_over_m: 1.0
    association_m: 1.5
    release_m: 0.1
policy:
  inputs:
  - latent
  kinds:
  - bc
  - ensemble
  datasets:
  - policy
  - dagger
  members: 5
  hidden:
  - 256
  - 16
  var_floor: 0.0001
  bootstrap: false
  nll_beta: 0.0
  variance_fit: joint
  lr: 0.001
  batch_size: 64
  epochs: 40
  bc_epochs: 40
  val_fraction: 0.1
  seed: 0
  encode_batch: 512
  bc_latent: sample
  propagation: mc
  action: mean
  unscented:
    alpha: 1.0
    beta: 2.0
    kappa: 0.0
  caution:
    quantile: 0.9
    floor: 0.5
    matched_speed: 0.95
eval:
  models:
  - BC
  levels:
  - - 2.0
    - 3.0
  - - 2.5
    - 3.5
  tracks: 6
  trials: 2
  seed: 2000
  workers: 2
  fleet: 1
  samples: 5
  members: 5
  bc_run_id: null
  ensemble_run_id: null
  failure_window_s: 1.0
  comparisons: []
  paper_table:
    BC:
    - 32
    - 12
    - 7
    BCE-UI1:
    - 32
    - 16
    - 10
    BCE-UI3:
    - 32
    - 20
    - 13
    BCE-UI5:
    - 32
    - 20
    - 17
  paper_levels:
  - - 0.0
    - 0.0
  - - 1.0
    - 2.0
  - - 1.5
    - 2.5
study:
  datasets:
  - policy
  - dagger
  seeds:
  - 0
  - 1
  - 2
  tracks: 20
  trials: 1
  seed: 4000
dagger:
  rounds: 2
  pilots:
  - BC
  - BCE-UI5
  episodes: 12
  laps: 2
  radius_noise: 1.0
  height_noise: 2.0
  seed: 0
uncertainty:
  propagations:
  - mc
  - unscented
  - mean
  samples: 5
  members: 5
  batch: 512
  seed: 0
report:
  path: reports/default/report.html
  figures: docs/figures
  account: docs/account.md
  perception_goal:
    r: 0.4
    theta: 2.5
    psi: 2.5
    phi: 6.0
tracking:
  uri: sqlite:///mlruns/lr-study/mlflow.db
  experiment: drone-racing
scale:
  name: default
seed: 0
force: false
vae_run_id: a3c07cf2b46f413d88faa006521c8bb0
executor: local
ray:
  address: ''
trainer:
  devices: 1
  strategy: auto
paths:
  datasets: datasets/default
normalisation:
  gate_pose:
    low:
    - 0.1
    - -0.6676
    - 0.9032
    - -1.5708
    high:
    - 20.0
    - 0.6676
    - 2.2384
    - 1.5708
  commands:
    low:
    - -1.0
    - -3.0
    - -3.0
    - -1.0
    high:
    - 7.0
    - 3.0
    - 3.0
    - 1.0
