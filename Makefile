# pcvnotes: `make book` builds the HTML book, `make test` proves it. Both set up .venv first.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
NB_BUILD := _build/notebooks
# chapters are the MyST notebooks under notes/ (files with a jupytext header)
CHAPTERS := $(shell grep -rl --include='*.md' '^jupytext:' notes | sort)
JOBS ?= 2

.PHONY: help env book pdf test unit notebooks chapter execute lint student student-pdf serve bench \
	mutants check-render clean

help:
	@echo "make book     build the HTML book into _build/html (warnings are errors)"
	@echo "make test     unit tests + every chapter run as a test (nbval)"
	@echo "make chapter CHAPTER=notes/04_motions/motions.md   run one chapter as a test"
	@echo "make lint     ruff over src, tests, notes' code"
	@echo "make pdf      the PDF edition (XeLaTeX), _build/latex/pcvnotes.pdf (TeX: see README)"
	@echo "make student  the book with solutions hidden, into _build/student/_build/html"
	@echo "make student-pdf  the student edition as PDF, _build/student/_build/latex/pcvnotes.pdf"
	@echo "make bench    benchmarks (pytest-benchmark)"
	@echo "make mutants  formula-mutation suite: every mutant must fail its module's unit tests"
	@echo "make serve    serve _build/html on http://localhost:8000"
	@echo "make clean    remove build products (keeps .venv)"

# The environment is rebuilt when environment.txt or pyproject.toml is newer than the stamp.
$(STAMP): environment.txt pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r environment.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	@touch $(STAMP)

env: $(STAMP)

# Chapters execute in parallel into the cache first (one BLAS thread per kernel, a kernel per core);
# the builds then read them from the cache.
EXECUTE := OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python book/_ext/execute_chapters.py
STUDENT_CONFIG := _build/student/_config.yml

book: $(STAMP)
	$(EXECUTE) $(CHAPTERS)
	$(BIN)/jupyter-book build . -W -n --keep-going
	@echo "The book is at file://$(CURDIR)/_build/html/index.html (or: make serve)"

pdf: $(STAMP)
	$(EXECUTE) $(CHAPTERS)
	$(BIN)/jupyter-book build . --builder pdflatex -W -n --keep-going
	@echo "The PDF edition is $(CURDIR)/_build/latex/pcvnotes.pdf"

$(STUDENT_CONFIG): _config.yml
	@mkdir -p _build/student
	sed -e 's/^\(    hide_solutions:\) false/\1 true/' -e 's|: book/_ext$$|: $(CURDIR)/book/_ext|' \
	  -e 's|^\(      - \)book/_latex/|\1$(CURDIR)/book/_latex/|' _config.yml > $@
	grep -q 'hide_solutions: true' $@

student: $(STAMP) $(STUDENT_CONFIG)
	$(EXECUTE) $(CHAPTERS)
	$(BIN)/jupyter-book build . --config $(STUDENT_CONFIG) --path-output _build/student -W -n --keep-going
	@echo "The student edition is at file://$(CURDIR)/_build/student/_build/html/index.html"

student-pdf: $(STAMP) $(STUDENT_CONFIG)
	$(EXECUTE) $(CHAPTERS)
	$(BIN)/jupyter-book build . --config $(STUDENT_CONFIG) --path-output _build/student --builder pdflatex -W -n --keep-going
	@echo "The student edition's PDF is $(CURDIR)/_build/student/_build/latex/pcvnotes.pdf"

# Chapters as notebooks for nbval; stale ones are removed so a deleted chapter cannot linger.
notebooks: $(STAMP)
	@test -n "$(CHAPTERS)" || { echo "no chapters found under notes/"; exit 1; }
	@rm -rf $(NB_BUILD) && mkdir -p $(NB_BUILD)
	@for ch in $(CHAPTERS); do \
	  out=$(NB_BUILD)/$${ch%.md}.ipynb; mkdir -p $$(dirname $$out); \
	  $(BIN)/jupytext --quiet --to ipynb --output $$out $$ch; \
	done
	@echo "$(words $(CHAPTERS)) chapters converted into $(NB_BUILD)"

test: notebooks
	$(BIN)/pytest -n $(JOBS) --dist loadscope tests $(NB_BUILD) --nbval-lax --nbval-current-env -p no:cacheprovider
	@if command -v chromium >/dev/null 2>&1 && test -f _build/html/index.html; then \
	  $(BIN)/python .ci/check_rendered_book.py _build/html; \
	else echo "(rendered-book check skipped: needs chromium and a built book, see .ci/run)"; fi

unit: $(STAMP)
	$(BIN)/pytest -n $(JOBS) tests

chapter: $(STAMP)
	@test -n "$(CHAPTER)" || { echo "usage: make chapter CHAPTER=notes/<folder>/<name>.md"; exit 2; }
	@mkdir -p $(NB_BUILD)/single
	$(BIN)/jupytext --quiet --to ipynb --output $(NB_BUILD)/single/$$(basename $(CHAPTER) .md).ipynb $(CHAPTER)
	$(BIN)/pytest --nbval-lax --nbval-current-env -p no:cacheprovider $(NB_BUILD)/single/$$(basename $(CHAPTER) .md).ipynb

execute: book

# chapters are linted as the Python they run (jupytext percent format); long Markdown lines and
# bare expressions (a notebook displays them) are not errors there
LINT_BUILD := _build/lint
lint: $(STAMP)
	$(BIN)/ruff check src tests .ci book/_ext benchmarks
	@rm -rf $(LINT_BUILD) && mkdir -p $(LINT_BUILD)
	@for ch in $(CHAPTERS); do \
	  $(BIN)/jupytext --quiet --to py:percent --output $(LINT_BUILD)/$$(basename $${ch%.md}).py $$ch; \
	done
	$(BIN)/ruff check --config "lint.extend-ignore = ['E402', 'E501', 'B018']" $(LINT_BUILD)/*.py

# BENCH_TIMER=time.process_time measures CPU time, steadier on a shared machine
BENCH_TIMER ?= time.perf_counter
bench: $(STAMP)
	$(BIN)/pytest benchmarks tests --benchmark-enable --benchmark-only -p no:cacheprovider \
	  --benchmark-timer $(BENCH_TIMER)

# writes book/generated/mutants.json, the table of the appendix "How strong are the proofs"
mutants: $(STAMP)
	$(BIN)/python tests/mutation/run.py --jobs $(JOBS)

check-render: $(STAMP)
	$(BIN)/python .ci/check_rendered_book.py _build/html

serve:
	$(BIN)/python -m http.server --directory _build/html 8000

clean:
	rm -rf _build build .pytest_cache .ruff_cache .hypothesis .benchmarks
