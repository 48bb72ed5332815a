site_name: pebc_torchrl
site_description: Pseudo-expert regularised offline RL (PEBC) for end-to-end driving, as a TorchRL loss module
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - docs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  omitted_files: info  # the result tables are reached through the pages' links
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - The loss: loss.md
  - Environment: environment.md
  - Training and datasets: training.md
  - Your own data: own_data.md
  - Benchmarks: benchmarks.md
  - Results: results.md
  - Architecture: architecture.md
  - Changelog: CHANGELOG.md
  - API reference:
      - Objectives: api/objectives.md
      - Networks and vocabulary: api/modules.md
      - Pseudo-expert and rewards: api/pseudo_expert.md
      - Data: api/data.md
      - Environment: api/envs.md
      - Evaluation: api/evaluation.md
      - Exact answers: api/exact.md
      - Training: api/training.md
      - Export: api/export.md
