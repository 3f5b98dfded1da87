# The same checks as `make lint`, run on every commit: `pip install pre-commit && pre-commit install`.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: type check (tools/typecheck.py)
        entry: .venv/bin/python tools/typecheck.py
        language: system
        types: [python]
        pass_filenames: false
