# The documentation site: mkdocs build --strict (CI, .ci/run), mkdocs serve (locally).
# Its dependencies are the `docs` extra in pyproject.toml.
site_name: formflight
site_description: Fully distributed robust formation flying of drone swarms (Gao, Li & Cai, Drones 2022)
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  readme_hook.py
hooks:
  - docs/readme_hook.py  # the Home page is the README (README.md stays the one copy)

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

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_root_heading: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: public
            extensions:
              - griffe_public_redundant_aliases  # `from .x import y as y` re-exports are public
            merge_init_into_class: true
            show_if_no_docstring: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started:
      - The paper's Section 5: paper.md
      - A tour: tour.md
      - The command line: command-line.md
      - Python API: python-api.md
  - Using formflight:
      - Scenario files: scenario-files.md
      - Result files: results.md
      - Reports and animations: reports.md
      - Network: network.md
      - Swarm: swarm.md
      - Quadrotors: quadrotors.md
      - Safety filter: safety.md
      - Shows: shows.md
      - Campaigns: campaigns.md
  - Inside:
      - How the simulation works: how-it-works.md
      - Theory: theory.md
      - Scale (sampled engine): scale.md
      - Continuous mode at scale: continuous-scale.md
      - Benchmarks: benchmarks.md
      - Architecture: architecture.md
  - Changelog: changelog.md
  - API reference:
      - formflight: api/formflight.md
      - formflight.scenario: api/scenario.md
      - formflight.engines: api/engines.md
      - formflight.results: api/results.md
      - formflight.campaign: api/campaign.md
      - formflight.runtime: api/runtime.md
      - formflight.plants: api/plants.md
      - formflight.safety: api/safety.md
      - formflight.core: api/core.md
      - formflight.gains: api/gains.md
      - formflight.network: api/network.md
