# `make report`: one self-contained HTML page of the scale's latest results in MLflow.
path: reports/${scale.name}/report.html
figures: docs/figures     # `make figures`: the README's pictures, copied from the latest runs
account: docs/account.md # why the policies failed on the noisy tracks and what fixed it, at the top
perception_goal:         # issue 10's goal for the CM-VAE on the held-out flight frames (m, deg),
  r: 0.4                 # the last row of the report's perception table
  theta: 2.5
  psi: 2.5
  phi: 6.0
