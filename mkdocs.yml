site_name: optivib
site_description: Vibration, displacement and 6-DOF pose of structures and machines from video
docs_dir: docs
strict: true
theme:
  name: material
  font: false          # no font requests: the site works offline
  features: [navigation.sections, navigation.top, content.code.copy]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - attr_list
  - mkdocs-click
  - pymdownx.superfences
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
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Boom vibration and a contact-sensor reference: tutorials/boom-contact-sensors.md
      - Footbridge with an image-assisted total station: tutorials/bridge-iats.md
      - Crane 6-DOF pose fusion: tutorials/crane-6dof-fusion.md
  - How-to:
      - Calibrate a camera: how-to/calibrate-camera.md
      - Choose a target size: how-to/choose-target-size.md
      - Monitor a live source: how-to/monitoring.md
      - Scale out on Dask: how-to/scaling-out.md
  - Reference:
      - Commands: reference/commands.md
      - Command-line interface (generated): reference/cli.md
      - Input formats: reference/input-formats.md
      - Output schema: reference/output-schema.md
      - Python API overview: reference/python-api.md
      - Python API:
          - reference/api/measure.md
          - reference/api/io.md
          - reference/api/track.md
          - reference/api/geometry.md
          - reference/api/signal.md
          - reference/api/sensors.md
          - reference/api/pose.md
          - reference/api/monitor.md
          - reference/api/scaleout.md
          - reference/api/report.md
          - reference/api/totalstation.md
          - reference/api/synth.md
      - Tests and data: reference/tests-and-data.md
  - Explanation:
      - The pipeline: explanation/pipeline.md
      - How the tracker works: explanation/tracker.md
      - How circular targets are measured: explanation/circles.md
      - Accuracy, uncertainty and speed: explanation/accuracy.md
      - Limitations: explanation/limitations.md
      - References: explanation/references.md
