# pre-commit install: the checks of `make lint` before every commit, with the project's own
# tools from .venv (make setup), so that the hook and CI run the same versions.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types: [python]
      - id: mypy
        name: mypy (pipeline/)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        files: ^pipeline/
