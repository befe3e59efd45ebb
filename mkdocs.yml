site_name: fusedge
site_description: Fuse 3-D data with 2-D images to reconstruct parts, fuse edge maps and measure critical dimensions for automated optical inspection.
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    scheme: default

# Generated content: the command reference from the CLI, the API pages from the packages, the benchmark
# tables from benchmarks/results/, stand-ins for pages other branches write (see each hook's docstring).
hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/api_reference.py
  - docs/hooks/benchmarks.py
  - docs/hooks/reserved_pages.py

exclude_docs: |
  hooks/
  figures/

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Commands: commands/index.md
  - File formats: formats.md
  - Methods: methods.md
  - Stages:
      - Measuring: measure.md
      - Fusing edge maps: fuse.md
      - Reconstruction: reconstruct.md
      - Calibration: calibration.md
      - Reports and exports: report.md
      - Batch runs: batch.md
  - Accuracy and speed: accuracy.md
  - Limitations and troubleshooting:
      - Limitations: limitations.md
      - Error messages: troubleshooting-errors.md
  - API reference: api/index.md
  - Architecture: architecture.md
