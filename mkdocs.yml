# The documentation site: `mkdocs build --strict` (pip install -e '.[docs]'); pages in docs/,
# the API reference from the docstrings (mkdocstrings). Nothing is fetched at build time.
site_name: swarm-mj
site_description: A MuJoCo multi-robot testbed for multi-agent RL with task-agnostic communication
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _ext/
  examples/rally_task/**/*.egg-info/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false  # no web fonts: the build and the site work offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_ext/rst_docstrings.py:RstDocstrings
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
            show_labels: false

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

nav:
  - Getting started: index.md
  - The env and its views: env.md
  - Robots:
      - Robots and physics: robots.md
      - The robot contract: robot-contract.md
      - Mixed robot teams: mixed-teams.md
  - Tasks:
      - The tasks: tasks.md
      - Write your own task: write-a-task.md
  - Communication: communication.md
  - Training: training.md
  - Export and deploy: deploy.md
  - Speed: speed.md
  - The Warp backend (GPU): warp.md
  - Experiments:
      - Running the experiments: experiments.md
      - Results: results.md
      - Pre-registration: preregistration.md
      - Earlier results: history/results-short.md
  - Recording and replay: recording.md
  - What is guaranteed: guarantees.md
  - Architecture: architecture.md
  - API reference:
      - api/index.md
      - The env: api/env.md
      - Views: api/views.md
      - Tasks: api/tasks.md
      - Robots and scenes: api/robots.md
      - Communication: api/comms.md
      - Recording: api/record.md
      - Deployment: api/deploy.md
      - Errors, configs, flags: api/errors.md
      - Training: api/training.md
