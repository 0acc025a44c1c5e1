# @package _global_
# `make ladder`: the oracle ladder as a study (beyond the paper), to see where gates are lost.
# The same heads as BC on other inputs, trained and flown like `make study`'s (its settings):
# BC on z (the paper's baseline), on the true next-gate pose (perfect perception, no camera),
# on the true pose and odometry, on z and odometry, and on the pose or z with the drone's
# attitude (roll and pitch, from its IMU).
defaults:
  - powered@study
eval:
  models: [BC, BC-pose, BC-pose-vel, BC-vel, BC-pose-att, BC-att]
  comparisons:             # what each rung adds
    - [BC-pose, BC]        # perfect perception
    - [BC-pose-vel, BC-pose]   # odometry, given perfect perception
    - [BC-vel, BC]         # odometry, from the camera
    - [BC-pose-vel, BC]    # both
    - [BC-pose-att, BC-pose]   # attitude, given perfect perception
    - [BC-att, BC]         # attitude, from the camera
