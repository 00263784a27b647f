# The two commands a newcomer needs (README.md):  make demo  and  make test.
# Everything else here is what those two call.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test venv lock check vcan bench clean

demo: venv  ## install, then run the main job on the embedded default
	$(PY) -m paretochair.daemon demo

test: venv  ## install, then run every check CI runs
	bash .ci/check

venv:
	bash .ci/venv

lock: ## re-pin constraints.txt from the current venv (run after changing dependencies)
	$(VENV)/bin/pip freeze --all --exclude-editable | grep -v -E '^(paretochair|pip)==' > constraints.txt

vcan: venv
	bash .ci/vcan

bench: venv
	$(PY) bench/run_all.py

clean:
	rm -rf .typecheck .cache build *.egg-info
