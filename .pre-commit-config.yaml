# Local hooks only: the tools come from the project's .venv (`make lint` installs them
# with the dev extra), so no hook environment is downloaded.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: pyright
        name: pyright
        # Checks what [tool.pyright] includes (src/) as a whole, not just the staged files;
        # the variable skips pyright-python's PyPI version check (no network).
        entry: env PYRIGHT_PYTHON_IGNORE_WARNINGS=1 .venv/bin/pyright
        language: system
        types: [python]
        pass_filenames: false
