site_name: varipole
site_description: Trajectory tracking for differential-drive robots by differential flatness and time-varying pole assignment
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - Theory: theory.md
  - Scenario format: scenario-format.md
  - Exporting plans: exporting-plans.md
  - Command line: cli.md
  - Gallery: gallery.md
  - API reference: api.md
  - Changelog: changelog.md
hooks:
  - docs/_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
exclude_docs: |
  _hooks.py
