# Circular race track (the paper's evaluation track). Noise per gate: radius + U(-RN, RN),
# height + U(0, HN). Named levels from the paper's Table 1 live in `levels`.
num_gates: 8
radius: 8.0
height: 2.0              # gate centre height of the noise-free track, m
radius_noise: 0.0
height_noise: 0.0
laps: 4                  # 4 laps x 8 gates = 32 gates, the paper's maximum
seed: 0
gate:
  opening: 1.2           # inner side of the square frame, m
  bar: 0.15              # frame bar thickness, m
  color: [1.0, 0.35, 0.0, 1.0]
levels:
  - [0.0, 0.0]
  - [1.0, 2.0]
  - [1.5, 2.5]
