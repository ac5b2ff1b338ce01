site_name: uav_subsume_env
site_description: >-
  Teams of fixed-wing UAVs flying through cities: a PettingZoo / Gymnasium env with
  6-DOF dynamics, Dryden turbulence and the subsumption guidance of composite rotations.
repo_name: uav_subsume_env
docs_dir: docs
site_dir: site
strict: true

# Pages generated from the code at build time (docs/hooks.py): envs/*.md.
hooks:
  - docs/hooks.py

# the raw result files stay in the repository; their READMEs are included by
# results/residual-rl.md and results/issue13.md
exclude_docs: |
  *.py
  __pycache__/
  /results/rl/
  /results/issue13/
  /results/issue16/
  /figures/results/
  /figures/*.pdf

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/griffe_rst.py:RstToMarkdown
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              warn_unknown_params: false
              warn_missing_types: false
            docstring_section_style: table
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
            show_source: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_if_no_docstring: false

nav:
  - Home: index.md
  - Environments:
      - envs/index.md
      - paper: envs/paper.md
      - paper_single: envs/paper_single.md
      - city: envs/city.md
      - city_single: envs/city_single.md
      - trap: envs/trap.md
      - geojson: envs/geojson.md
      - manhattan: envs/manhattan.md
      - nofly: envs/nofly.md
      - formation: envs/formation.md
  - Physics and guidance:
      - Frames and conventions: concepts/frames.md
      - Equations of motion: concepts/dynamics.md
      - Wind and Dryden turbulence: concepts/wind.md
      - Autopilot: concepts/autopilot.md
      - Subsumption by composite rotations: concepts/subsumption.md
      - The layers and the governor: concepts/layers.md
  - How-to:
      - Evaluate a policy: how-to/evaluate.md
      - Train with SB3: how-to/train-sb3.md
      - Train with RLlib: how-to/train-rllib.md
      - Train with BenchMARL: how-to/train-benchmarl.md
      - Add a city: how-to/add-city.md
      - Add a layer: how-to/add-layer.md
      - Write your own layer: how-to/user-layer.md
  - Results:
      - Reproducing the paper: results/reproduction.md
      - Residual RL: results/residual-rl.md
      - Issue 13 raw tables: results/issue13.md
      - Benchmarks: results/benchmarks.md
  - Internals: INTERNALS.md
  - API reference:
      - api/index.md
      - uav_subsume_env: api/package.md
      - envs: api/envs.md
      - guidance: api/guidance.md
      - dynamics: api/dynamics.md
      - world: api/world.md
      - rotations: api/rotations.md
      - evaluation: api/evaluation.md
      - agents: api/agents.md
