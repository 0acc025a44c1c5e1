# @package _global_
# The paper's data sizes (300k perception, 17k policy images); meant for a GPU machine.
scale:
  name: paper
collect:
  perception:
    images: 300000
    shard_size: 1000
  policy:
    images: 17000
vae:                     # the reference's training settings (Bonatti et al.)
  epochs: 50
  batch_size: 32
  lr: 0.0001
policy:
  epochs: 100
  bc_epochs: 100
