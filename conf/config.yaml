# Root config. One group per folder; `scale` (smoke | default | paper) comes last so it can
# resize every other group. Override anything from the command line, e.g.
#   python -m pipeline.stages.collect scale=smoke collect.seed=3
defaults:
  - base_config          # the schema: pipeline/schema.py
  - sim: pyflyt
  - track: circle
  - expert: pursuit
  - collect: base
  - fly: base
  - vae: cmvae
  - policy: ensemble
  - eval: paper
  - study: powered
  - dagger: base
  - uncertainty: quality
  - report: html
  - tracking: mlflow
  - scale: default
  - _self_

seed: 0
force: false            # recompute a stage even when a finished output with the same config exists
vae_run_id: null        # train-ensemble / eval: use this train-vae run instead of the latest
# Where collect units and flights (eval, study, sweep, dagger) run: local = a process pool of
# collect.workers / eval.workers; ray = as many Ray actors (pip install -e '.[ray]').
executor: local
ray:
  address: ""           # "" = start a local Ray instance; auto or ray://host:port = join a cluster
# Lightning's devices for the trainings. Several GPUs: trainer.devices=4 trainer.strategy=ddp
# (Lightning's DistributedDataParallel); never run by this project's tests (no GPU here).
trainer:
  devices: 1
  strategy: auto
paths:
  datasets: datasets/${scale.name}

# Normalisation ranges of the labels (reference: Bonatti et al. 2019). Gate pose is
# (r [m], theta [rad], psi [rad], phi [rad]); commands are (vx, vy, vz [m/s], yaw_rate [rad/s]).
normalisation:
  gate_pose:
    low: [0.1, -0.6676, 0.9032, -1.5708]    # r, theta = -38.25 deg, psi = 51.75 deg, phi = -90 deg
    high: [20.0, 0.6676, 2.2384, 1.5708]    # r, theta = +38.25 deg, psi = 128.25 deg, phi = +90 deg
  commands:
    low: ${sim.command.low}
    high: ${sim.command.high}
