"""`make train-ensemble`: the BC baseline and the policy ensemble on the frozen CM-VAE encoder.

Usage: python -m pipeline.stages.train_ensemble [scale=smoke] [policy.members=5] [vae_run_id=...]
       [force=true]
Each policy gets its own MLflow run (stage=train-ensemble, tag policy=bc|ensemble); a finished
run with the same config, encoder and data is reused unless force=true.
"""

from __future__ import annotations

from pipeline import cli
from pipeline.config import load_config
from pipeline.models.policy_training import train_policies


def main(overrides: list[str]) -> dict[str, str]:
    """Train the BC baseline and the ensemble; returns {kind: MLflow run id}."""
    return train_policies(load_config(overrides))


if __name__ == "__main__":
    cli.run(main)
