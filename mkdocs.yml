# The documentation site: docs/*.md as written, plus docs/reference.md, the API reference that mkdocstrings
# generates from hypgeo's docstrings. `make docs` builds it with --strict, so a docstring the handler cannot parse
# (a malformed section, an argument the signature lacks) fails the build. griffe reads the sources statically
# (allow_inspection: false): building imports neither hypgeo nor torch.
#
# The docstrings are reStructuredText in Google sections (:math:, .. math::, :func:, :class:, :mod:, ...), the one
# markup of hypgeo and hypliloc; the griffe extension docs/extensions/rst_docstrings.py rewrites each into the
# Markdown mkdocstrings renders: cross references become autorefs links (code where the target has no entry), and
# formulas MathML, converted at build time by latex2mathml. MathML rather than KaTeX or MathJax: browsers lay it
# out natively (Chromium since 109, Firefox, Safari), so the site serves no script and nothing comes from a CDN at
# build or view time, and the converter is a pure-Python pin of the docs extra, where KaTeX and MathJax come from
# apt (libjs-katex 0.16, libjs-mathjax 2.7) or npm only, a script and font tree to vendor into the site. Every
# formula of hypgeo and hypliloc converts (tests/docs/test_reference_markup.py) and is laid out as mathematics in
# headless Chromium (tests/docs/test_reference_browser.py); css/mathml.css picks an installed math font.
site_name: hypgeo
site_description: Numerically careful hyperbolic geometry (Poincare ball) and hyperbolic layers for PyTorch
docs_dir: docs
site_dir: build/site
exclude_docs: /extensions/
theme:
  name: mkdocs
  # the theme would load highlight.js from a CDN; the site serves everything it shows itself
  highlightjs: false
extra_css: [css/mathml.css]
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
            extensions: [docs/extensions/rst_docstrings.py]
            docstring_style: google
            members_order: source
            filters: ["!^_"]
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
