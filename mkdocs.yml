site_name: deepc-casadi
site_description: Data-enabled Predictive Control (DeePC) built in CasADi, with pluggable λ_g tuners
docs_dir: docs
site_dir: site
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

hooks:
  - mkdocs_hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - User guide:
      - The DeePC problem: problem.md
      - Writing your own plant: custom_plant.md
      - Writing your own tuner: custom_tuner.md
      - Your own scenario: custom_scenario.md
      - Built-in tuners: tuners.md
      - Closed-loop behaviour: closed_loop.md
      - Exporting C: export.md
  - Evaluation:
      - Reproducing the paper: reproducing.md
      - Results: results.md
      - Performance: performance.md
      - Reliability: reliability.md
      - Solver notes: solver_notes.md
  - API reference:
      - deepc_casadi: api/deepc_casadi.md
      - plants: api/plants.md
      - tuners: api/tuners.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # example scripts are included verbatim from the repository (tests run them)
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
