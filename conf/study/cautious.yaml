# @package _global_
# `make cautious`: Algorithm 1 that uses its uncertainty (beyond the paper). BCE-UI5-cautious is
# BCE-UI5 slowed over the ground where its members disagree more than on the training tracks
# (policy.caution), flown beside BC, BCE-UI5 and BCE-UI5-slow (its control: BCE-UI5 slowed by a
# constant to the same mean speed) on the harder tracks where the learned models
# fail, past the training tracks' gate-to-gate steps (docs/studies.md, "Where the failures
# fall"). Trained and flown like `make study`'s models (its settings); the levels and track
# seeds are those of the harder-track studies, so its flights pair with theirs.
defaults:
  - powered@study
study:
  seed: 4000
eval:
  models: [expert, BC, BCE-UI5, BCE-UI5-cautious, BCE-UI5-slow]
  levels: [[2.0, 3.0], [2.5, 3.5]]
  comparisons:
    - [BCE-UI5-cautious, BCE-UI5]       # what slowing down where the members disagree adds
    - [BCE-UI5-cautious, BCE-UI5-slow]  # ... beyond flying as slowly everywhere
    - [BCE-UI5-slow, BCE-UI5]
    - [BCE-UI5-cautious, BC]
    - [BCE-UI5, BC]
