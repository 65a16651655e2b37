# The documentation site: docs/*.md as written, plus docs/reference.md, the API reference that mkdocstrings
# generates from hypgeo's docstrings. `make docs` builds it with --strict, so a docstring the handler cannot parse
# (a malformed section, an argument the signature lacks) fails the build. griffe reads the sources statically
# (allow_inspection: false): building imports neither hypgeo nor torch.
site_name: hypgeo
site_description: Numerically careful hyperbolic geometry (Poincare ball) and hyperbolic layers for PyTorch
docs_dir: docs
site_dir: build/site
theme:
  name: mkdocs
nav:
  - Documentation: index.md
  - Architecture: architecture.md
  - Numerics: numerics.md
  - "hypgeo.nn and hypgeo.distributions, by example": api.md
  - "API reference (from the docstrings)": reference.md
  - Distributions: distributions.md
  - "HypLiLoc": hypliloc.md
  - "HypLiLoc data": data.md
  - "HypLiLoc simulator": simulator.md
  - "HypLiLoc results": results.md
  - "Reproducing on Oxford": reproduce-oxford.md
  - "Device check (CUDA)": device-check.md
  - Changelog: changelog.md
validation:
  links:
    # The pages are read on GitHub too, and cite the code by relative links out of docs/ (e.g.
    # ../examples/poincare_vae/README.md), which mkdocs cannot resolve: reported, not failed.
    not_found: info
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            allow_inspection: false
            docstring_style: google
            members_order: source
            filters: ["!^_"]
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
