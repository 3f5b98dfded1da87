# The project's documentation: `make docs` builds it with --strict (every warning fails).
site_name: LLM-Drone
site_description: >-
  Aerial additive manufacturing: an LLM plans block designs, a Crazyflie builds them, vision
  verifies.
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Overview: index.md
  - Getting started: getting-started.md
  - Commands: commands.md
  - Deployment and security: deployment.md
  - Real hardware:
      - A real camera: camera.md
      - Flying a real Crazyflie: crazyflie.md
  - The planner: planner.md
  - Recording, replay and the live view: recording.md
  - Vision: vision.md
  - The simulator: sim.md
  - Architecture: architecture.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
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
