# `make study`: the paper's ranking measured with power. Every model of eval.models is trained
# once per policy seed (train-ensemble with policy.seed=s; finished runs are reused) and flown on
# `tracks` seeded tracks per level of eval.levels, the same tracks and motor noise for every model
# and seed. Intervals resample tracks and seeds (pipeline/stats.py); eval.comparisons are paired.
datasets: [policy, dagger] # policy.datasets of every training: make all's policies (after make dagger)
seeds: [0, 1, 2]         # policy.seed of each training; at least one
tracks: 20               # per level; at least 2
trials: 1
seed: 3000               # root of the track seeds: another stream than eval's 6 tracks. A track's
                         # seeds come from (seed, the level's position in eval.levels, track
                         # index): to pair with another study, fly the same list of levels
