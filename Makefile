# Two entry points for a fresh machine (Debian 12, Python 3.11, root): see README.md.
VENV ?= .venv
PY := $(VENV)/bin/python
SCENE ?= scenes/lcd.xml
PYTEST_ARGS ?=

.PHONY: setup setup-test render test doctor ci-check

setup:
	scripts/setup.sh

setup-test:
	SIMCAPTURE_EXTRAS=test scripts/setup.sh

render: setup
	$(PY) -m simcapture.render $(SCENE)

doctor: setup
	$(PY) -m simcapture doctor

# CI (.ci/run sets SIMCAPTURE_CI=1): a missing JIT variant, Ray, optiland or chromium fails the run
# here, before pytest; a skip for anything but a GPU fails it after (tests/conftest.py).
ci-check:
	$(PY) -m simcapture doctor --brief --ci

# pytest exits 5 when no test was collected: that is a broken suite, not a pass.
test: setup-test
	$(PY) -m simcapture doctor --brief $(if $(SIMCAPTURE_CI),--ci)
	$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing the suite" >&2; exit 1; fi; exit $$rc
