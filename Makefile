# Two commands do all the set-up: `make run` and `make test`. Each creates .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

# constraints.txt is the locked environment: the exact versions the reference results were made with.
# `make run` installs what running needs; `make test` adds the test extra (pytest, Ray, psycopg).
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -c constraints.txt -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install -c constraints.txt -e '.[test]'
	touch $(TEST_STAMP)

.PHONY: install run test bench lock
install: $(STAMP)

# Re-resolve the newest versions pyproject.toml allows into a scratch venv and write them to constraints.txt.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/pip install --upgrade pip
	.venv-lock/bin/pip install -e '.[test]'
	{ echo "# The locked environment: exact versions of every package a fresh .venv resolves (make install uses it as"; \
	  echo "# pip constraints). Refresh: make lock (a scratch venv from pyproject.toml without constraints, then pip freeze)."; \
	  .venv-lock/bin/pip freeze --exclude-editable | grep -v '^forscene-bench'; } > constraints.txt
	rm -rf .venv-lock

run: $(STAMP)
	$(BIN)/forscene-bench run --model resnet_depth

test: $(TEST_STAMP)
	$(BIN)/python -m pytest -q

bench: $(TEST_STAMP)
	$(BIN)/python speed/bench_data.py
	$(BIN)/python speed/bench_sunrgbd.py
	$(BIN)/python speed/bench_evaluator.py
	$(BIN)/python speed/bench_training.py
	$(BIN)/python speed/bench_nn.py
