# The manual: `mkdocs build --strict` (./scripts/test runs it) or `mkdocs serve`.  The build
# needs no network: no plugin downloads anything, and the theme's fonts are the system's.
site_name: robokin
site_description: DH tables to URDF, Pinocchio kinematics, calibration from measured poses, and meshcat views
docs_dir: docs
strict: true

theme:
  name: material
  font: false  # the system's fonts: the page fetches nothing from Google Fonts
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - The table format: table-format.md
  - Commands: commands.md
  - Calibration in practice: calibration.md
  - Planning the poses: poses.md
  - Inverse kinematics: ik.md
  - Seeing the arm: view.md
  - The URDF contract: urdf-contract.md
  - Python:
      - Python API: python-api.md
      - API reference: api.md
  - Speed:
      - Speed: speed.md
      - Benchmarks: benchmarks.md
      - Inverse kinematics benchmarks: benchmarks_ik.md
  - Layout: layout.md

validation:
  omitted_files: warn
  # a link to a file outside docs/ (benchmarks.md, which scripts/bench.py writes, links to the
  # scripts it compares) is no error; tests/test_readme.py checks that every relative link of
  # the README and of docs/*.md names a file of the repository
  not_found: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn  # a link to a heading that does not exist fails the strict build

hooks:
  - scripts/mkdocs_hooks.py  # the docstrings' Sphinx roles shown as (linked) code

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null  # robokin's docstrings are prose with ``code``, not sections
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            show_if_no_docstring: false
            heading_level: 3
