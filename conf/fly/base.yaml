# `python -m pipeline.stages.fly`: fly a pilot on seeded tracks and report gates passed.
pilot: expert
tracks: 3
seed: 1000               # track k uses seed + k
plot: null               # path of a top-down PNG of the flights, or null
