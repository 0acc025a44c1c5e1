# `make report`: one self-contained HTML page of the scale's latest results in MLflow.
path: reports/${scale.name}/report.html
figures: docs/figures     # `make figures`: the README's pictures, copied from the latest runs
account: docs/account.md # why the policies failed on the noisy tracks and what fixed it, at the top
