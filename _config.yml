# Jupyter Book 1 configuration of pcvnotes. Build with `make book` (warnings are errors).
title: "pcvnotes: Estimation with Uncertain Geometry"
author: "The pcvnotes authors, after W. Förstner (Selected Notes, 2024) and Davis, Clarkson & Rolland (2003)"
copyright: "2026"
only_build_toc_files: true
exclude_patterns:
  - ".venv/*"
  - "_build/*"
  - "build/*"
  - "**.ipynb_checkpoints"
  - ".pytest_cache/*"
  - ".ci/*"
  - "README.md"
  - "tests/*"
  - "src/*"

execute:
  # Chapters run at build time; a jupyter-cache keeps unchanged chapters from re-running.
  execute_notebooks: cache
  cache: "_build/.jupyter_cache"
  timeout: 600
  allow_errors: false
  exclude_patterns: []

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist
    - substitution

bibtex_bibfiles:
  - book/references.bib

# PDF edition (`make pdf`): XeLaTeX through jupyter-book's LaTeX class, one document
latex:
  latex_engine: xelatex
  use_jupyterbook_latex: true
  latex_documents:
    targetname: pcvnotes.tex

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  home_page_in_navbar: true
  use_multitoc_numbering: true

# Offline book: no Binder, Colab or Thebe (they need a network). Each page can be downloaded as
# .md or .ipynb from its download button and run locally (README, "Run one chapter").
launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""
  thebe: false

sphinx:
  local_extensions:
    local_mathjax: book/_ext
    student_edition: book/_ext
    proof_strength: book/_ext
    api_reference: book/_ext
    latex_fixes: book/_ext
    notebook_downloads: book/_ext
  extra_extensions:
    - sphinx_proof
    - sphinx_exercise
  config:
    # a failing cell fails the build (Jupyter Book does not do this by default)
    nb_execution_raise_on_error: true
    nb_execution_show_tb: true
    # Markdown outputs (the ledger's coverage and power tables) are parsed as MyST: tables,
    # cross-references to the package reference
    nb_render_markdown_format: myst
    # sympy results render as typeset math, not as PNG
    nb_mime_priority_overrides:
      - ["html", "text/latex", 5]
    numfig: true
    math_numfig: true
    math_eqref_format: "({number})"
    numfig_secnum_depth: 1
    bibtex_reference_style: author_year
    bibtex_default_style: plain
    # set true for the student edition (`make student`)
    hide_solutions: false
    html_theme_options:
      use_download_button: true
      use_fullscreen_button: true
      repository_url: ""
      launch_buttons: {}
    html_show_copyright: true
    suppress_warnings:
      - "mystnb.unknown_mime_type"
    # PDF: no index (the API reference is the index); a stand-in for bbm.sty (book/_latex)
    latex_use_xindy: false
    latex_domain_indices: false
    latex_additional_files:
      - book/_latex/bbm.sty
    latex_elements:
      printindex: ""
      papersize: a4paper
      # FreeFont for text (Sphinx's default for XeLaTeX); DejaVu Sans Mono for code and outputs,
      # which print characters such as the superscript T that FreeMono lacks
      fontpkg: |
        \setmainfont{FreeSerif}[Extension=.otf, UprightFont=*, ItalicFont=*Italic, BoldFont=*Bold, BoldItalicFont=*BoldItalic]
        \setsansfont{FreeSans}[Extension=.otf, UprightFont=*, ItalicFont=*Oblique, BoldFont=*Bold, BoldItalicFont=*BoldOblique]
        \setmonofont{DejaVu Sans Mono}[Scale=MatchLowercase]
    # API reference (book/api): numpydoc docstrings through napoleon; no intersphinx (no network
    # at build time), so types outside the package are listed here as known, not resolved
    autodoc_member_order: bysource
    autodoc_typehints: none
    autosummary_generate: false
    napoleon_google_docstring: false
    napoleon_numpy_docstring: true
    napoleon_use_rtype: false
    napoleon_preprocess_types: false
    nitpick_ignore_regex:
      # parameter types of numpydoc docstrings ("array_like (..., K, 3)", "{'s', 'zeta'}") are
      # words, not classes; references to the package itself stay checked
      - ["py:class", "(?!pcvnotes\\.).*"]
      - ["py:exc", ".*[ <>=(].*"]
      - ["py:obj", "(?!pcvnotes\\.).*"]
