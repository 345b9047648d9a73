# Git hooks with the checks CI runs (`pip install -e ".[dev]" && pre-commit install`).
# Local hooks: they use the ruff and mypy of the environment, pinned by pyproject.toml's extras.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (lint, import order)
        entry: ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy (public API and the protocols)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
