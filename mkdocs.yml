# The documentation site: `pip install -e '.[docs]'`, then `mkdocs serve` (http://127.0.0.1:8000)
# or `mkdocs build --strict` (tests/test_docs.py runs the latter in CI and fails on any warning).
site_name: invlight
site_description: Differentiable spherical-harmonic inverse lighting (Ramamoorthi & Hanrahan 2001) in JAX
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

# The hook puts the repository's README (home page), notebooks and dataset/benchmark READMEs
# into the site, rewrites links between repository files into links between pages, and
# generates the CLI reference from the typer commands (docs/hooks/site.py says how).
hooks:
  - docs/hooks/site.py
exclude_docs: |
  /hooks/

markdown_extensions:
  - admonition
  - tables
  - toc: {permalink: true}
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false      # rendered with the outputs committed (tests/test_notebooks.py re-executes them)
      include_source: true
      cache: false        # its cache would be a folder in the working directory
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions: ["docs/hooks/griffe_extensions.py:LazyExports", "docs/hooks/griffe_extensions.py:SphinxRoles"]
            docstring_style: numpy
            filters: public
            members_order: source
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Conventions: conventions.md
  - User guide:
      - Prefiltering environment maps: guide/prefilter.md
      - Rendering objects and datasets: guide/render.md
      - Recovering the lighting: guide/fit.md
      - Your own data: guide/own-data.md
      - Looking at the lighting: guide/view.md
      - Lighting out to other tools: guide/export.md
      - Many fits at once: guide/batch.md
      - Files: guide/files.md
      - The forward model in Python: guide/forward-model.md
      - Refining depth through the fit (jax.grad): guide/refine.md
  - Notebooks:
      - Quickstart: notebooks/quickstart.ipynb
      - Prefiltering: notebooks/prefilter.ipynb
      - Rendering: notebooks/render.ipynb
      - From a capture to a fit: notebooks/capture.ipynb
      - Real photographs (DiLiGenT): notebooks/real_photos.ipynb
      - Depth refinement through the fit: notebooks/refine.ipynb
  - Command line: cli.md
  - API reference:
      - invlight: api/invlight.md
      - invlight.sh: api/sh.md
      - invlight.irradiance: api/irradiance.md
      - invlight.frames: api/frames.md
      - invlight.convert: api/convert.md
      - invlight.color: api/color.md
      - invlight.envmap: api/envmap.md
      - invlight.prefiltering: api/prefiltering.md
      - invlight.cameras: api/cameras.md
      - invlight.io: api/io.md
      - invlight.geometry: api/geometry.md
      - invlight.capture: api/capture.md
      - invlight.transfer: api/transfer.md
      - invlight.render: api/render.md
      - invlight.sensor: api/sensor.md
      - invlight.synth: api/synth.md
      - invlight.fit: api/fit.md
      - invlight.refine: api/refine.md
      - invlight.errors: api/errors.md
  - Measured figures: figures.md
  - Synthetic datasets: data_synth/README.md
  - Benchmarks: benchmarks/README.md
  - Architecture: architecture.md
  - Migration: migration.md
  - Design notes:
      - The fit: design/fit.md
      - Real-photo estimation: design/photos.md
