# Control policies on the frozen CM-VAE latent (`make train-ensemble`).
inputs: [latent]         # latent (z ~ q(z|x), the paper) | gate_pose (true next gate: privileged) |
                         # velocity (heading-frame odometry) | attitude (roll, pitch: the IMU);
                         # any distinct combination
kinds: [bc, ensemble]    # which policies make train-ensemble trains
datasets: [policy]       # policy-kind files of datasets/<scale>/ to train on (make dagger adds dagger)
members: 5               # ensemble size M; any first m members can be used at test time
hidden: [256, 16]        # trunk of every member and of the BC baseline (reference BC policy)
var_floor: 1.0e-4        # added to softplus(raw variance), normalised units
bootstrap: false         # true: each member weighs each sample by its own Poisson(1) count
nll_beta: 0.0            # beta-NLL (Seitzer et al. 2022; beyond the paper): each sample's NLL
                         # weighted by its predicted variance^beta, held constant in the gradient,
                         # so the mean is no longer fitted least where the variance is large;
                         # 0 = the paper's Gaussian NLL, 1 = the mean's gradient of an MSE
variance_fit: joint      # joint (the paper): the variance's NLL trains the whole member |
                         # head (beyond the paper): only its output layer, on the trunk's
                         # features held constant, so with nll_beta=1 a member's mean and
                         # trunk learn from the MSE's gradient alone, as the BC baseline's do
lr: 0.001
batch_size: 64
epochs: 40
bc_epochs: 40
val_fraction: 0.1        # of the episodes, held out whole
seed: ${seed}
encode_batch: 512        # images per encoder call when caching q(z|x) of the policy set
bc_latent: sample        # the BC baseline's z in training and in flight: sample (one z ~ q(z|x),
                         # the paper) | mean (z = mu; beyond the paper: the posterior's noise
                         # hides what z carries, docs/results-history.md, "The attitude inside z")
# Test time (eval, sweeps): how q(z|x) is propagated and how the command is chosen.
propagation: mc          # mc (the paper's N samples) | unscented (2d+1 sigma points) | mean (z = mu)
action: mean             # mean (the paper: mixture mean) | mode (densest mode of the mixture)
unscented:               # sigma-point spread; alpha = 1e-3 is unstable in float32 here
  alpha: 1.0
  beta: 2.0
  kappa: 0.0
caution:                 # the cautious ensembles (BCE-UI5-cautious; beyond the paper) slow down
                         # where their members disagree: vx, vy and the yaw rate (the path over
                         # the ground, not its shape) times min(1, max(floor, q / e)), e the
                         # frame's epistemic std score, q its `quantile` over the ensemble's
                         # validation frames (the training tracks), set by train-ensemble
  quantile: 0.9
  floor: 0.5
  matched_speed: 0.95    # BCE-UI5-slow, its control: that constant factor everywhere instead,
                         # the cautious model's mean speed (its laps took 1.052x BCE-UI5's on
                         # the flights both finished in study 5fcf6940: 1 / 1.052 = 0.95)
