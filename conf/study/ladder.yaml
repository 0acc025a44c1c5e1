# @package _global_
# `make ladder`: the oracle ladder as a study (beyond the paper), to see where gates are lost.
# The same heads as BC on other inputs, trained and flown like `make study`'s (its settings):
# BC on z (the paper's baseline), on the true next-gate pose (perfect perception, no camera),
# on the true pose and odometry, and on z and odometry.
defaults:
  - powered@study
eval:
  models: [BC, BC-pose, BC-pose-vel, BC-vel]
  comparisons:             # what each rung adds
    - [BC-pose, BC]        # perfect perception
    - [BC-pose-vel, BC-pose]   # odometry, given perfect perception
    - [BC-vel, BC]         # odometry, from the camera
    - [BC-pose-vel, BC]    # both
