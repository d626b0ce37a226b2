# The documentation site: MkDocs Material + mkdocstrings (numpydoc). Build it with
#   pip install ".[docs]" && mkdocs build --strict      (site/index.html; `mkdocs serve` to browse)
# --strict turns every warning (a broken link, a docstring that does not parse) into an error;
# tests/test_docs.py runs that build. The tutorials are the Python scripts in docs/tutorials/
# (jupytext percent format): mkdocs-jupyter executes each into a page with its output and
# figures, and tests/test_tutorials.py runs each as a script, so none can rot.
site_name: dspgd
site_url: https://dspgd.readthedocs.io/
site_description: Model-free adaptive optics - SPGD and decoupled SPGD, batched physical optics
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks/sphinx_roles.py
exclude_docs: |
  hooks/
nav:
  - Home: index.md
  - Tutorials:
      - "1. The first closed loop": tutorials/first_loop.py
      - "2. For HCIPy and OOPAO users": tutorials/hcipy_users.py
      - "3. A paper figure, read with xarray": tutorials/paper_figure.py
      - "4. A parameter study on Dask": tutorials/dask_sweep.py
      - "5. Choosing gains with tune_gains": tutorials/tune_gains.py
      - "6. Training a policy in the Gymnasium environment": tutorials/gym_policy.py
  - User guide:
      - Experiments and results: experiments.md
      - Parameter studies: sweeps.md
      - "Scaling study (beyond the paper)": scaling.md
      - "Bandwidth study (beyond the paper)": bandwidth.md
      - The lab bench: bench.md
      - Gymnasium environments: gym.md
      - Reliability: reliability.md
      - Methods: methods.md
      - Physics: physics.md
      - Design: design.md
      - Benchmarks: benchmarks.md
  - API reference: api.md
plugins:
  - search
  # the tutorials (jupytext percent scripts) run while the site is built, so that every page
  # shows its printed output and figures; DSPGD_DOCS_EXECUTE=false builds without running them
  - mkdocs-jupyter:
      include: ["tutorials/*.py"]
      execute: !ENV [DSPGD_DOCS_EXECUTE, true]
      allow_errors: false
      include_source: true
      ignore_h1_titles: true
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            merge_init_into_class: true
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
