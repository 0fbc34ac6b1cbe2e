site_name: safe-joint-env
site_description: Robust joint position, velocity and acceleration limits for joint-acceleration RL
repo_name: safe-joint-env
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [docs/.build-src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            separate_signature: true
nav:
  - Home: index.md
  - Guides:
      - The math: core.md
      - What is guaranteed: guarantees.md
      - The shield: shield.md
      - Your own MuJoCo robot: own-robot.md
      - The reaching tasks: tasks.md
      - Torch and float32: torch.md
      - mjlab (MuJoCo Warp): mjlab.md
      - Training and evaluation: training.md
      - Reproductions and errata: reproductions.md
  - API reference:
      - The core: api.md
      - Wrappers: api-wrappers.md
      - Torch: api-torch.md
      - mjlab: api-mjlab.md
      - MuJoCo envs: api-envs.md
      - Command line: cli.md
