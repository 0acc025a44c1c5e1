# @package _global_
# The main job: `make all` on a 2-core CPU within about 45 minutes.
scale:
  name: default
