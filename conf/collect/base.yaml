# `make collect`: perception images around gates and expert flights for the policy.
seed: ${seed}
workers: 2
perception:
  images: 60000
  shard_size: 500        # images per work unit; shards are seeded by index, so output ignores `workers`
  distance: [0.5, 8.0]   # m from the gate centre (the next gate is at most ~7 m away in flight)
  bearing_deg: 60.0      # max angle between the gate's normal and the line from the gate to the drone
  height: [-1.5, 1.5]    # m, relative to the gate centre
  roll_pitch_deg: 18.0
  in_view: 0.85          # keep a pose only if the gate centre lies inside this fraction of the FOV
  radius_noise: 1.5      # tracks drawn for perception span the evaluation's noise range
  height_noise: 2.5
policy:
  images: 40000          # frames of expert flights; the CM-VAE trains on them too (vae.flight_frames)
  laps: 2                # laps per episode; each episode flies a freshly drawn noisy track
  radius_noise: 1.0
  height_noise: 2.0      # gate-to-gate climbs up to 2 m: the policies fail wherever a climb exceeds
                         # what their flights showed (docs/results-history.md, "Climbs beyond the
                         # training flights")
  perturbation:          # Ornstein-Uhlenbeck noise on the executed command; labels stay the expert's
    sigma: [0.6, 0.6, 0.3, 0.25]
    tau_s: 0.5           # noise correlation time
    on_fraction: 0.5     # fraction of time the noise is switched on
    burst_s: 1.0         # mean length of an on (or off) burst
heldout:                 # labelled expert flights on noisy tracks (policy schema, same perturbation)
  images: 4000           # per level; `pipeline.stages.uncertainty` scores the policies on them
  levels:                # the noisy levels of the evaluation
    - ${track.levels[1]}
    - ${track.levels[2]}
