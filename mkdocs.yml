# The documentation site: bash scripts/docs.sh builds it into site/ (git-ignored), warnings as errors.
site_name: sportspose
site_description: A workbench for sports motion-capture labs, after the SportsPose paper
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
strict: true
validation:
  nav:
    omitted_files: info          # a page not in the nav below is still built (and linked from the pages)
    not_found: warn
  links:
    not_found: warn
    anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Command-line options: options.md
  - File formats: formats.md
  - Datasets and clusters: batch.md
  - Calibration boards: boards.md
  - Comparing calibrations: calibration_compare.md
  - Refining a calibration: calibration_refine.md
  - Scene points: scene_points.md
  - QA results and reports: qa-results.md
  - Overlays and galleries: overlay.md
  - Detection speed and devices: detection.md
  - Cameras out of time and the rig check: time-offsets-and-rig-check.md
  - Several people in view: people.md
  - Architecture: architecture.md
  - Hostile and broken input: hostile-input.md
  - Shared steps: shared-steps.md
  - API reference:
      - api/index.md
      - Protocols: api/protocols.md
      - Cameras: api/camera.md
      - Reconstruction: api/reconstruction.md
      - Arrays and exports: api/io.md
      - Validation: api/validation.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [build/docs-src]        # scripts/docs.sh links sportspose/{protocols,pipeline,qa} there
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
