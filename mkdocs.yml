# The documentation site: .venv/bin/mkdocs serve (http://127.0.0.1:8000) or mkdocs build --strict (site/);
# make test builds it strictly, so that no page or link breaks. The front page is README.md (docs/_hooks).
site_name: eco_torchrl
site_description: Reinforcement-learning eco car-following on NGSIM I-80 with TorchRL
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, navigation.top, search.highlight, content.code.copy]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            docstring_style: null
            show_signature_annotations: false
            filters: ["!^_"]
hooks:
  - docs/_hooks/readme_index.py
exclude_docs: |
  _hooks/
not_in_nav: |
  figures/
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Get started:
      - Tutorial: tutorial.md
      - Usage: usage.md
  - How-to guides:
      - Recipes: howto.md
      - Data: data.md
      - Sweeps: sweeps.md
      - Populations: population.md
      - Reports and figures: report.md
      - SUMO co-simulation: sumo_cosim.md
      - Other RL libraries: peers.md
  - Reference:
      - Config keys: reference/config.md
      - API: reference/api.md
      - Metric definitions: metrics.md
      - Config and files: config_and_files.md
      - The pretrained policy: model_card.md
      - Changelog: CHANGELOG.md
  - Explanation:
      - The reward: reward.md
      - Safety layer: safety.md
      - Training engine: training.md
      - Algorithms: algorithms.md
      - Architecture: architecture.md
      - Reliability: reliability.md
      - Testing: testing.md
  - Studies:
      - Table 1 and fuel models: results.md
      - Results at a glance (0.4.0): highlights.md
      - Stress suite: stress.md
      - Honest motion: catch_up.md
      - Beyond I-80: generalization.md
      - The traffic behind: platoon.md
      - Real vehicles (FASTSim): energy.md
      - A preview of the leader: preview.md
      - Oracle: oracle.md
      - Fuel against distance, choosing a default: distance.md
      - MPC: mpc.md
      - IDM calibration and synthetic data: calibrate_synthetic.md
      - SUMO fuel models: sumo_fuel.md
      - Benchmarks: benchmarks.md
