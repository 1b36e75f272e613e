site_name: jaxsnake
site_description: A differentiable simulator of planar snake robots in JAX (the complex model of Liljebäck et al., 2013).
docs_dir: docs
strict: true

# Files of docs/ that are not pages of the site: the gallery script and this site's hook.
exclude_docs: |
  /gallery.py
  /hooks.py

# The notebooks (notebooks/*.ipynb) and the benchmark plots (benchmarks/results/*.png) live
# outside docs/; the hook adds them to the site's files and points links at them.
hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - content.code.copy
    - search.suggest
    - toc.follow
  palette:
    - scheme: default
      primary: teal
      accent: amber
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      primary: teal
      accent: amber
      toggle:
        icon: material/weather-sunny
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: "¤"
      toc_depth: 3
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      # Measured figures are included from benchmarks/results/, never copied into prose.
      base_path: [!relative $config_dir]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false  # the notebooks are stored with their outputs
      cache: false
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: null  # the docstrings are Markdown (**Arguments:**, **Returns:**)
            heading_level: 3
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_bases: true
            show_signature_annotations: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_if_no_docstring: false
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - The model, equation by equation: model.md
      - Friction laws: friction.md
      - Choosing a solver: solvers.md
      - Slopes, obstacles and paths: environments.md
      - Batches and sweeps: sweeps.md
      - Steady gaits as periodic orbits: periodic-orbits.md
      - Optimisation and identification: optimisation.md
      - Command line and configs: cli.md
  - Examples:
      - examples/index.md
      - notebooks/01_model_tour.ipynb
      - notebooks/02_gait_maps.ipynb
      - notebooks/03_gait_optimisation.ipynb
      - notebooks/04_friction_identification.ipynb
      - notebooks/05_stick_slip.ipynb
      - notebooks/06_obstacle_aided_locomotion.ipynb
      - notebooks/07_gait_stability.ipynb
  - API reference:
      - Models: api/models.md
      - Friction: api/friction.md
      - Gaits: api/gaits.md
      - Controllers: api/controllers.md
      - Rollouts and solvers: api/rollouts.md
      - Sweeps: api/sweeps.md
      - Optimisation: api/optimisation.md
      - Fitting: api/fitting.md
      - Plots: api/plots.md
      - Extending: api/extending.md
  - Verification: verification.md
  - Benchmarks:
      - benchmarks/index.md
      - Throughput: benchmarks/throughput.md
      - Solver table: benchmarks/solver-table.md
      - Torque-controlled joints: benchmarks/torque-scheme.md
      - Torque control in the implicit step: benchmarks/torque-stepping.md
      - Convergence among pegs: benchmarks/peg-convergence.md
      - Where a step spends its time: benchmarks/step-anatomy.md
      - Walking a batch in compacted groups: benchmarks/walk-compaction.md
      - Smoothed friction in the implicit step: benchmarks/smoothed-stepping.md
      - Large robots: benchmarks/large-robots.md
      - Slopes and obstacles: benchmarks/environments.md
      - Gait optimisation: benchmarks/optimisation.md
      - Tuning on Coulomb ground: benchmarks/coulomb-tuning.md
      - Gait optimisation on Coulomb ground: benchmarks/optimisation-coulomb.md
      - Gait optimisation with torque-limited servos: benchmarks/optimisation-servo.md
      - G19C with a larger budget: benchmarks/coulomb-budget.md
      - Steady objectives: benchmarks/steady-objectives.md
      - Stability map: benchmarks/stability-map.md
      - Orbit or rollout: benchmarks/settling.md
      - Friction identification: benchmarks/friction-fit.md
  - Developers:
      - Architecture and extending: architecture.md
