site_name: mcaplace
site_description: Multi-scale place recognition on MCAP robot logs
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
strict: true
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Commands and options: commands.md
  - Recognisers and evaluation: recognisers.md
  - The method: method.md
  - Inputs, outputs and channels: formats.md
  - Viewing in Foxglove: viewer.md
  - Live: live.md
  - Batch and clusters: batch.md
  - Python API, ROS 2 and descriptors: api.md
  - Bad input, crashes and untrusted files: reliability.md
  - Results, speed and memory: performance.md
  - Results in full: results.md
  - Architecture: architecture.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
