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
