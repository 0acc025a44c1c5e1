# @package _global_
# Seconds to a few minutes: tests and CI.
scale:
  name: smoke
collect:
  perception:
    images: 300
    shard_size: 100
  policy:
    images: 300
    laps: 1
  heldout:
    images: 100
fly:
  tracks: 1
track:
  laps: 1
vae:
  epochs: 1
  batch_size: 32
policy:
  epochs: 2
  bc_epochs: 2
  batch_size: 32
eval:
  tracks: 1
  trials: 1
