site_name: passivempc
site_description: Nonlinear model predictive control with a passivity constraint
docs_dir: docs
site_dir: site
use_directory_urls: true

theme:
  name: material
  font: false            # no web fonts: the site is built and read offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: indigo

exclude_docs: |
  hooks/
  tools/
  javascripts/mathjax/README.md

hooks:
  - docs/hooks/build_support.py

plugins:
  - search
  - markdown-exec
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
      toc_depth: 3
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax-config.js
  - javascripts/mathjax/tex-svg.js

extra_css:
  - stylesheets/extra.css

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - What the library does: features.md
  - Concepts: concepts.md
  - Tutorials:
      - Your own model: tutorials/own-model.md
      - The paper's arm (Figs. 3-8): tutorials/paper-arm.md
      - Passive, standard and pointwise MPC: tutorials/comparison.md
      - Choosing beta and gamma (P0): tutorials/choosing-beta-gamma.md
      - Terminal sets and dual mode: tutorials/terminal-sets.md
      - Reading a certificate: tutorials/certificates.md
      - Real-time solvers: tutorials/solvers.md
      - Driving hardware (step API): tutorials/hardware.md
      - Robustness campaigns (Dask): tutorials/campaign.md
  - Gallery:
      - gallery/index.md
      - Flexible-joint arm: gallery/robot.md
      - Mass-spring-damper chain: gallery/msd-chain.md
      - DC motor: gallery/dc-motor.md
  - API reference:
      - passivempc: api/index.md
      - Public modules: api/modules.md
  - Performance: performance.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
