# The two commands of the README: `make demo` and `make test`. Each sets itself up on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.rbpf-installed

.PHONY: setup test demo bench gpu-check clean-outputs

$(STAMP): pyproject.toml .ci/setup.sh
	PYTHON=$(PYTHON) VENV=$(VENV) bash .ci/setup.sh
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m trainers.demo

bench: $(STAMP)
	$(PY) -m rbpf.benchmark

clean-outputs:
	rm -rf outputs/*/ && touch outputs/.gitkeep

gpu-check: $(STAMP)
	$(PY) -m trainers.gpu_check
