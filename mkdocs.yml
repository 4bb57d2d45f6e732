# The documentation site: `pip install ".[docs]"`, then `mkdocs serve` (or
# `mkdocs build --strict -d DIR`, as CI does). The API reference and the CLI reference are
# generated at build time (docs/hooks/generate.py); the tutorials are the executed copies of
# the notebooks (docs/notebooks/, written by `python docs/build_notebooks.py`).
site_name: cisopt
site_description: Converter-grid interaction stability safety filters for ESS frequency support
# Placeholders until the project has a public home (the same as pyproject's [project.urls]).
site_url: https://cisopt.github.io/cisopt/
repo_url: https://github.com/cisopt/cisopt
repo_name: cisopt/cisopt
edit_uri: ""
copyright: Copyright &copy; 2026 the cisopt authors, MIT License

docs_dir: docs
# Not pages: the scripts beside them and the data files of README figures and tables.
exclude_docs: |
  *.py
  /hooks/
  /results/
  /bench_systems*
  /notebooks/timings.json
  /figures/systems/

hooks:
  - docs/hooks/generate.py

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.highlight
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: Light mode

nav:
  - Home: index.md
  - Guides:
      - Extending cisopt: extending.md
  - Tutorials:
      - notebooks/index.md
      - "01 The stability region": notebooks/01_stability_region.ipynb
      - "02 Projection methods": notebooks/02_projection_methods.ipynb
      - "03 Frequency regulation": notebooks/03_frequency_regulation.ipynb
      - "04 Benchmark systems": notebooks/04_benchmark_systems.ipynb
  - Command line: cli.md
  - API reference:
      - api/index.md
      - cisopt.model: api/model.md
      - cisopt.region: api/region.md
      - cisopt.projection: api/projection.md
      - cisopt.envs: api/envs.md
      - cisopt.agents: api/agents.md
      - cisopt.baselines: api/baselines.md
      - cisopt.benchmark: api/benchmark.md
      - cisopt.validate: api/validate.md
      - cisopt.parallel: api/parallel.md

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
      include_source: true
      ignore_h1_titles: true  # the nav's short titles, not each notebook's long first heading
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/griffe_rst.py:RstToMarkdown
            docstring_style: google
            docstring_options:
              # cisopt documents related parameters together ("lo, hi: Bounds"): griffe
              # cannot match such a name to the signature, nor find its type there.
              warn_unknown_params: false
              warn_missing_types: false
            heading_level: 2
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            merge_init_into_class: true
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
