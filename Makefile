# ks: set-up, tests, demo pipeline and benchmarks. The first target that needs the virtual
# environment creates .venv and installs the package with its dependencies, at the exact versions
# of requirements.lock (hashes checked). `make test-latest` is the upgrade canary: the newest
# releases in a separate venv, ignoring the lock. `make lock` refreshes the lock.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
LOCK   := requirements.lock
# the `robots` extra (robosuite's model files), installed --no-deps: pipelines/lock_robots.py says why
ROBOTS_LOCK := requirements-robots.lock
TOOLS  := pipelines/install-tools.in
LATEST := .venv-latest
LOCKER := .venv-lock
export OMP_NUM_THREADS ?= 2
export MPLBACKEND := Agg

.PHONY: all install demo test test-fast test-latest lock bench bench-full fuzz lint clean egg ketchup grape

all: test

# Locked install: check that the lock covers pyproject.toml (else stop and say `make lock`), then
# install exactly the lock (no resolver, no unpinned download) and the package itself on top.
$(STAMP): pyproject.toml $(LOCK) $(ROBOTS_LOCK) $(TOOLS)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python pipelines/check_lock.py $(LOCK) pyproject.toml $(TOOLS) --extra robots=$(ROBOTS_LOCK)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(ROBOTS_LOCK)
	@# pip check, robosuite's own runtime dependencies aside (the robots extra is its model files only)
	$(BIN)/python -m pip check > $(VENV)/pip-check.txt || true
	@if grep -v -e '^robosuite ' -e '^No broken requirements' $(VENV)/pip-check.txt; then \
	    echo "error: pip check found broken requirements (above)"; exit 1; fi
	touch $(STAMP)

install: $(STAMP)

## demo: run the whole pipeline on the shipped sample data (artifacts in build/demo/)
demo: $(STAMP)
	$(MAKE) --no-print-directory -f pipelines/demo.mk KS=$(BIN)/ks OUT=build/demo all

## test: the whole test suite on the locked install (slow end-to-end tests included, as CI runs it)
test: $(STAMP)
	$(BIN)/python -m pytest -q

## test-fast: the suite without the slow end-to-end tests
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

## test-latest: upgrade canary -- the newest release of every dependency and build tool (lock ignored)
## in $(LATEST), then the whole suite. It fails on a deprecation notice from the build (build/latest-install.log)
## and on a DeprecationWarning in the suite (pyproject.toml's filterwarnings make them errors). Run it
## before `make lock`; its versions go to build/latest-versions.txt.
test-latest:
	test -x $(LATEST)/bin/python || $(PYTHON) -m venv $(LATEST)
	mkdir -p build
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip setuptools wheel
	$(LATEST)/bin/python -m pip install --verbose --upgrade --upgrade-strategy eager --no-build-isolation -e '.[dev]' \
	    > build/latest-install.log 2>&1 || { tail -30 build/latest-install.log; exit 1; }
	@if grep -inE 'deprecat|no longer be supported' build/latest-install.log; then \
	    echo "error: the build printed deprecation notices (above; build/latest-install.log)"; exit 1; fi
	$(LATEST)/bin/python -m pip freeze --exclude-editable > build/latest-versions.txt
	KS_LATEST_BUILD_TOOLS=1 $(LATEST)/bin/python -m pytest -q

## lock: refresh requirements.lock to the newest releases that pyproject.toml admits (pip-tools,
## with hashes), and requirements-robots.lock (the robots extra, its files without its dependencies).
## KEEP=1 keeps the current pins and only adds what pyproject.toml gained.
lock:
	test -x $(LOCKER)/bin/python || $(PYTHON) -m venv $(LOCKER)
	$(LOCKER)/bin/python -m pip install --quiet --upgrade pip-tools
	$(LOCKER)/bin/pip-compile --quiet $(if $(KEEP),,--upgrade) --generate-hashes --allow-unsafe --extra dev \
	    --strip-extras --no-emit-index-url --no-emit-find-links --no-emit-trusted-host \
	    --output-file $(LOCK) pyproject.toml $(TOOLS)
	$(LOCKER)/bin/python pipelines/lock_robots.py pyproject.toml $(ROBOTS_LOCK) $(if $(KEEP),--keep,)

## bench: every benchmark in its quick form (under 10 minutes on 2 cores), printed as ratios against
## baselines measured in the same run. The MuJoCo release-against-release comparison (bench_mujoco.py,
## which installs the older release) runs only in bench-full; bench_mosd.py needs KS_MOSD_DIR (else it
## says it skipped).
BENCH_QUICK := \
	"bench_evaluate.py --quick" \
	"bench_ingest.py --quick" \
	"bench_kmp.py --quick" \
	"bench_mosd.py --no-plain" \
	"bench_parallel.py --trials 4" \
	"bench_perception.py --quick" \
	"bench_robots.py --quick" \
	"bench_task.py --repeats 5"
bench: $(STAMP)
	@for b in $(BENCH_QUICK); do echo "== benchmarks/$$b"; $(BIN)/python benchmarks/$$b || exit 1; done

## bench-full: every benchmarks/bench_*.py at its full size (the long comparisons; tens of minutes)
bench-full: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

## fuzz: the damaged-input test of every reader at length (100 mutated cases per reader; the suite runs 6)
fuzz: $(STAMP)
	KS_FUZZ_CASES=$${KS_FUZZ_CASES:-100} $(BIN)/python -m pytest -q tests/test_fuzz.py

lint: $(STAMP)
	$(BIN)/ruff check ks_cli tests benchmarks sample_data pipelines

## egg / ketchup / grape: each task pipeline from the sample data to a task result
egg ketchup grape: $(STAMP)
	$(MAKE) --no-print-directory -f pipelines/demo.mk KS=$(BIN)/ks OUT=build/demo task-$@

clean:
	rm -rf build
