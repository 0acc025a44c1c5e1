"""Velocity-loop step response, the world's tuned gains (sim.controller) against PyFlyt's stock
cf2x gains in the same run: rise times to 63% and 90%, overshoot, and the speed-up ratio.

Deterministic (seeded motor noise), so one repeat is the median.
"""

from __future__ import annotations

import copy

from pipeline.sim.factory import build_world
from pipeline.sim.response import velocity_step_responses


def run(plain: dict) -> dict[str, float]:
    stock = copy.deepcopy(plain)
    stock["sim"]["controller"] = None
    out: dict[str, float] = {}
    rise: dict[str, dict[str, float]] = {}
    for variant, cfg in (("tuned", plain), ("stock", stock)):
        world = build_world(cfg)
        for r in velocity_step_responses(world):
            axis = r.name.split()[0]
            out[f"step_{axis}_rise63_s_{variant}"] = r.rise_63_s
            out[f"step_{axis}_rise90_s_{variant}"] = r.rise_90_s
            out[f"step_{axis}_overshoot_{variant}"] = r.overshoot
            rise.setdefault(axis, {})[variant] = r.rise_63_s
        world.close()
    for axis, times in rise.items():
        out[f"step_{axis}_rise63_stock_vs_tuned"] = times["stock"] / times["tuned"]
    return out
