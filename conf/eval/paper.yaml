# `make eval`: closed-loop flights of every model at every noise level (the paper's Table 1).
models: [expert, BC, BCE-UI1, BCE-UI3, BCE-UI5]   # BCE = the ensemble with eval.samples / eval.members
levels: ${track.levels}
tracks: 6                # noisy tracks per level (the authors' protocol: 6 tracks x 2 trials)
trials: 2
seed: 2000               # track k of level l has seed derive(seed, l, k): every model sees the same
workers: 2
fleet: 1                 # flights a worker flies in lockstep, one policy call for all (RacingFleet)
samples: 5               # N latent samples of the generic `BCE` model (sweeps)
members: ${policy.members}   # M members used by the ensemble models (any prefix of the trained ones)
bc_run_id: null          # explicit train-ensemble runs; null = latest finished of the scale
ensemble_run_id: null
failure_window_s: 1.0    # uncertainty before failure: the last second of a failed flight vs the rest
comparisons:             # paired differences a - b on the same tracks and seeds (when both flew)
  - [BCE-UI5, BC]
  - [BCE-UI5, BCE-UI1]
  - [BCE-UI1, BC]
paper_levels:            # the noise levels (RN, HN) of the paper's Table 1, in its order
  - [0.0, 0.0]
  - [1.0, 2.0]
  - [1.5, 2.5]
paper_table:             # Arnez et al. 2021, Table 1: average gates traversed of 32 at paper_levels
  BC: [32, 12, 7]
  BCE-UI1: [32, 16, 10]
  BCE-UI3: [32, 20, 13]
  BCE-UI5: [32, 20, 17]
