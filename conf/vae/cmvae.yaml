# Cross-modal VAE (`make train-vae`). Reference: Bonatti et al. 2019, unconstrained version.
latent_dim: 10
decoder: light           # light | reference (the reference decoder is ~3x slower to train on a CPU)
gate_head: unconstrained # unconstrained | constrained
beta: 0.005              # KL weight; the KL is averaged over latent dims, the image MSE over pixels.
                         # 0.05 until 2026-12-16; at 0.005 q(z|x) is narrow enough that one sample
                         # carries the gate and the tilt (docs/results-history.md, "A tighter
                         # posterior");
                         # vae.beta=0.05 vae.decode_attitude=false gives the earlier CM-VAE
gate_weight: 1.0
decode_attitude: true    # beyond the paper: the gate head also estimates the camera's roll and
                         # pitch (weight gate_weight), so that z carries the tilt the expert's
                         # level-frame commands depend on (docs/results-history.md, "The attitude
                         # inside z")
lr: 0.001
lr_schedule: constant    # constant | cosine (annealed to 0 over the training's steps; docs/studies.md,
                         # "The CM-VAE's learning rate annealed")
batch_size: 64
epochs: 12
flight_frames: true      # also train on the expert flights' frames (policy.h5) with their next-gate pose:
                         # the perception set alone misses the views met in flight (DESIGN.md 7)
val_fraction: 0.1
seed: ${seed}
precision: auto          # auto: bf16-mixed on CPUs with AVX512-BF16 and on GPUs with bf16, else 32
channels_last: true
num_workers: 0           # the perception set is held in memory; batches are sliced, not loaded
distance_bands_m: [0.0, 1.0, 2.0, 4.0, 6.0, 20.0]  # r error on the held-out flight frames per band of
                         # true distance to the next gate (m): the last metre before a gate,
                         # where it fills or leaves the view, is where r goes wrong (README)
tracker:                 # beyond the paper: the next gate held across a flight's frames on the
                         # vehicle's odometry, reported where the picture has lost it; measured
                         # on the held-out flight frames (`<set>_tracked_gate_mae_*`), flies
                         # nothing (docs/studies.md, "Perception across frames"); tuned on the
                         # DAgger frames only
  take_over_m: 1.0       # within this distance of the held gate, the held gate is reported
  association_m: 1.5     # a frame's estimate belongs to the held gate within this distance of it
  release_m: 0.1         # the held gate is let go this far before its plane
