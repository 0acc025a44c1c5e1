"""`make study`: every model trained with several seeds, flown on many seeded tracks.

Usage: python -m pipeline.stages.study [scale=smoke] [study.seeds=[0,1,2]] [study.tracks=20]
       [study.datasets=[policy,dagger]] [eval.models=[BC,BCE-UI5]] [eval.levels=[[1,2]]]
For each policy seed s it trains (or reuses) the train-ensemble runs with policy.seed=s on
study.datasets (by default the expert flights and make dagger's on-policy frames), then
flies eval.models on eval.levels, study.tracks tracks x study.trials trials per level, and logs
run stage=study: Table 1 with bootstrap intervals over tracks and seeds, the paired
differences of eval.comparisons with permutation p-values, and flights.csv.
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from pipeline import cli
from pipeline.closed_loop import EvalResult, HeadKey, Protocol, evaluate, model_specs, validate
from pipeline.config import load_config, to_python
from pipeline.models.policy_training import train_policies


def validate_study(cfg: DictConfig) -> list[int]:
    """The study's policy seeds, after every check of its settings."""
    validate(cfg)  # the study's own ranges: pipeline.schema.Study
    model_specs(cfg)
    return list(to_python(cfg.study.seeds))


def main(overrides: list[str]) -> EvalResult:
    """Train every policy seed (reusing finished runs), fly the study, log stage=study."""
    cfg = load_config(overrides)
    seeds = validate_study(cfg)
    # Every training reads study.datasets; the study run's params say so too.
    datasets = f"policy.datasets=[{','.join(cfg.study.datasets)}]"
    OmegaConf.update(cfg, "policy.datasets", list(cfg.study.datasets))
    specs = model_specs(cfg)
    heads: dict[tuple[str, ...], set[str]] = {}
    for spec in specs.values():
        heads.setdefault(spec.inputs, set()).add(spec.head)
    run_ids: list[dict[HeadKey, str | None]] = []
    for seed in seeds:
        ids: dict[HeadKey, str | None] = {}
        for inputs, kinds in sorted(heads.items()):
            print(f"study: policy seed {seed}, inputs {list(inputs)}, {sorted(kinds)}", flush=True)
            training = load_config(
                [
                    *overrides,
                    datasets,
                    f"policy.seed={seed}",
                    f"policy.inputs=[{','.join(inputs)}]",
                    f"policy.kinds=[{','.join(sorted(kinds))}]",
                ]
            )
            trained = train_policies(training)
            ids.update({(kind, inputs): run_id for kind, run_id in trained.items()})
        run_ids.append(ids)
    protocol = Protocol(cfg.study.tracks, cfg.study.trials, cfg.study.seed)
    return evaluate(cfg, "study", protocol, run_ids=run_ids or None)


if __name__ == "__main__":
    cli.run(main)
