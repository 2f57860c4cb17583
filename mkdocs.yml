# The documentation site: `.venv/bin/mkdocs build --strict` (scripts/test.sh) writes site/;
# `.venv/bin/mkdocs serve` previews it. The pages are docs/*.md, readable on GitHub as they are.
site_name: twsbr_jax
site_description: >-
  Batched JAX simulation, robustness maps, gradient tuning and worst-case search of a
  two-wheeled self-balancing robot under PID, LQR and sliding-mode control
repo_url: https://github.com/twsbr-jax/twsbr_jax  # a placeholder, as in pyproject.toml
edit_uri: ""
docs_dir: docs
site_dir: site
strict: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy

hooks:
  - scripts/mkdocs_hooks.py  # figures of results/ on the site; Sphinx roles of the docstrings

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
      # GitHub's anchors, so that a link `page.md#a-heading` works on GitHub and on the site
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]  # this checkout's package, not an installed one
          options:
            extensions:
              - scripts/mkdocs_hooks.py:SphinxRoles
            docstring_style: null  # the docstrings are prose (Markdown-compatible), no sections
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_bases: false
            show_labels: false
            show_if_no_docstring: true  # a NamedTuple's fields, documented by their comments in the code
            members_order: source
            filters: ["!^_"]  # no private or dunder members
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            heading_level: 2

nav:
  - Home: index.md
  - Using it:
      - Command line: cli.md
      - Study files: study-files.md
      - Python API: python-api.md
      - Provenance and replay: provenance.md
      - Your own controller: own-controller.md
      - Real hardware: hardware.md
      - Scaling out (Dask): scaling-out.md
  - Analyses:
      - Tuning: tuning.md
      - Robust tuning: robust-tuning.md
      - Worst cases and margins: worst-cases.md
      - Sensitivity: sensitivity.md
      - Rare events (fall probabilities): rare-events.md
      - Certificates: certify.md
      - Design reports: report.md
      - Robustness maps: robustness.md
  - Results:
      - Reproduction of the paper: reproduction.md
      - LQR designs and the nonlinear plant: nonlinear.md
      - Performance: performance.md
  - The model:
      - The model document: model.md
      - Model choices: model-choices.md
      - Reliability: reliability.md
      - Architecture: architecture.md
  - API reference:
      - reference/index.md
      - Simulation: reference/simulation.md
      - Controllers: reference/controllers.md
      - Sweeps and studies: reference/sweeps.md
      - Tuning: reference/tuning.md
      - Analyses: reference/analyses.md
      - Hardware and model types: reference/model.md
