# Control policies on the frozen CM-VAE latent (`make train-ensemble`).
members: 5               # ensemble size M; any first m members can be used at test time
hidden: [256, 16]        # trunk of every member and of the BC baseline (reference BC policy)
var_floor: 1.0e-4        # added to softplus(raw variance), normalised units
bootstrap: false         # true: each member weighs each sample by its own Poisson(1) count
lr: 0.001
batch_size: 64
epochs: 40
bc_epochs: 40
val_fraction: 0.1        # of the episodes, held out whole
seed: ${seed}
encode_batch: 512        # images per encoder call when caching q(z|x) of the policy set
