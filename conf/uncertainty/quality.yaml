# `python -m pipeline.stages.uncertainty` (also run by `make eval`): how good is the predictive
# uncertainty of the ensemble on labelled frames? Nominal = the policy set's validation split
# (the episodes train-ensemble held out); noisy = the held-out sets of collect.heldout.
propagations: [mc, unscented, mean]   # policy.propagation values compared
samples: ${eval.samples}              # N of the mc propagation
members: ${eval.members}              # M ensemble members
batch: 512                            # frames per forward call
seed: ${seed}                         # latent samples of the mc propagation
