"""`make eval`: every model on every noise level, the paper's Table 1 beside ours, in MLflow.

Usage: python -m pipeline.stages.eval [scale=smoke] [eval.models=[BC,BCE-UI5]] [eval.tracks=6]
       [eval.samples=5 eval.members=5 for the generic BCE model] [vae_run_id=...]
Models: expert (the ceiling), BC, BCE-UI1, BCE-UI3, BCE-UI5 (N = 1, 3, 5 latent samples,
M = eval.members), and BCE (N = eval.samples, M = eval.members). The protocol is the
authors' (eval.tracks = 6 tracks x eval.trials = 2 per level, one training); `make study`
flies the powered version over several training seeds.
"""

from __future__ import annotations

from pipeline import cli
from pipeline.closed_loop import EvalResult, Protocol, evaluate, validate
from pipeline.config import load_config


def main(overrides: list[str], parent_run_id: str | None = None) -> EvalResult:
    """Fly the models, log the table; returns the eval run id and per (model, level) summary."""
    cfg = load_config(overrides)
    validate(cfg)
    return evaluate(cfg, "eval", Protocol.of_eval(cfg), parent_run_id=parent_run_id)


if __name__ == "__main__":
    cli.run(main)
