# Two entry points on a fresh clone: `make demo` and `make test`. Both set up .venv themselves.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench robust figures clean venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP) lint
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

# Ctrl-C: the demo stops every process it started and says so in one line (status 130); make
# would add a line of its own for that status, so 130 ends the recipe quietly
demo: $(STAMP)
	@$(BIN)/python -m mavlink_tools.demo || { rc=$$?; test $$rc -eq 130 || exit $$rc; }

bench: $(STAMP)
	$(BIN)/python -m bench

robust: $(STAMP)
	$(BIN)/python -m pytest -q -m robust
	$(BIN)/python -m bench.robust

figures: $(STAMP)
	$(BIN)/python -m bench.figures

clean:
	rm -rf $(VENV) out build *.egg-info
