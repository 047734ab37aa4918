site_name: torchrl_htse
site_description: Quality-diversity reinforcement learning for TorchRL (HTSE, DvD-PPO, QD-PPO)
docs_dir: docs
strict: true
# the benchmarks' generated tables, included by the pages that discuss them
not_in_nav: |
  /generated/
theme:
  name: material
  features:
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Recipes: recipes.md
  - What a run leaves: inspecting-runs.md
  - Results: results.md
  - Reproducing the paper: reproducing.md
  - Tasks: tasks.md
  - Your own environment: your-own-environment.md
  - The method: method.md
  - DPP selection: dpp.md
  - Performance: performance.md
  - Scale-out on Ray: scale-out.md
  - Bad input and what it says: errors.md
