# pre-commit hooks: `.venv/bin/pre-commit install` once, then they run on every commit.
# Local hooks with PyPI dependencies (no hook repositories to clone).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --fix
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
      - id: check-added-large-files
        name: no files over 1 MB (results figures, notebooks)
        entry: check-added-large-files --maxkb=1024
        language: python
        additional_dependencies: ["pre-commit-hooks==6.0.0"]
      - id: nbstripout
        name: notebooks are committed without outputs
        entry: nbstripout
        language: python
        additional_dependencies: ["nbstripout==0.9.1"]
        files: \.ipynb$
