# Read the Docs: the documentation site, built with MkDocs from mkdocs.yml (the tutorials are
# executed while it builds; see the docs extra in pyproject.toml).
version: 2
build:
  os: ubuntu-24.04
  tools:
    python: "3.12"
mkdocs:
  configuration: mkdocs.yml
  fail_on_warning: true
python:
  install:
    - method: pip
      path: .
      extra_requirements:
        - docs
        - sweep
        - fits
        - peers
        - gym
        - bench
