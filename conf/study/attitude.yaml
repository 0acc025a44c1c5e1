# @package _global_
# `make attitude`: the paper's ranking on camera + attitude (beyond the paper). The same models
# as Table 1, each head also given the drone's roll and pitch (policy.inputs=[latent,attitude],
# its IMU): the labels are commands in the level heading frame and the camera tilts with the
# body, so the image alone leaves them ambiguous (docs/results-history.md, "The missing input"). Trained and
# flown like `make study`'s models (its settings).
defaults:
  - powered@study
eval:
  models: [BC-att, BCE-UI1-att, BCE-UI3-att, BCE-UI5-att]
  comparisons:
    - [BCE-UI5-att, BC-att]
    - [BCE-UI5-att, BCE-UI1-att]
    - [BCE-UI1-att, BC-att]
