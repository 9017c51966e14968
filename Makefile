# Two commands do all the set-up on a fresh machine:
#   make fly    - build .venv and fly the door-crossing mission in the embedded SITL
#   make test   - build .venv and run the test suite
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
# The CPU wheel of torch lies on this kind of machine's disk; an open range would pull a
# multi-GB CUDA build, so torch is pinned and installed first.
TORCH   ?= torch==2.13.0
EXTRAS  ?= sim,ml,plots,view,dev,fuzz,ray
# make fly: a held-out room (world seeds >= 1,000,000 are never trained on).
SEED    ?= 1000007
PYTEST_ARGS ?=
SOAK_MINUTES ?= 10
FUZZ_SECONDS ?= 30

.PHONY: fly test test-flights test-slow lint bench install clean soak fuzz

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e '.[$(EXTRAS)]'
	touch $@

install: $(STAMP)

fly: $(STAMP)
	$(BIN)/i2s-flight mission mission_skills/missions/door_cross.yaml --seed $(SEED)

test: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# The many-episode mission suites (minutes of flying): CI runs them after `make test`.
test-flights: $(STAMP)
	$(BIN)/python -m pytest -q -m 'flight and not slow' $(PYTEST_ARGS)

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports

# The soak flight: repeated door missions with injected faults, then the invariant report.
soak: $(STAMP)
	$(BIN)/python -m soak --minutes $(SOAK_MINUTES)

# make bench BENCH_ARGS=--quick (a 3-4 minute smoke check), BENCH_ARGS="--only servo_step"
bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py $(BENCH_ARGS)

# Each atheris fuzzer for FUZZ_SECONDS, then a table (the fuzz extra: atheris).
fuzz: $(STAMP)
	$(BIN)/python -m fuzz --all --seconds $(FUZZ_SECONDS)

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .import_linter_cache .grimp_cache
