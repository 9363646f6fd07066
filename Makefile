# The two commands that matter: `make sim` runs the main job, `make test` the whole suite.
# Both work on a fresh clone: they create .venv and install what is missing first.
VENV   := .venv
PY     := $(VENV)/bin/python
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: sim test lint fuzz bootstrap clean

bootstrap:
	@scripts/bootstrap.sh

sim: bootstrap
	$(PY) -m edgeloc sim $(ARGS)

test: bootstrap lint
	$(PY) -m pytest $(ARGS)

lint: bootstrap
	$(VENV)/bin/ruff check edgeloc tests fuzz
	$(VENV)/bin/ruff format --check edgeloc tests fuzz

# Coverage-guided fuzzing of every wire codec and parser (atheris), time-boxed:
# make fuzz ARGS="--seconds 60"
fuzz: bootstrap
	scripts/fuzz.sh $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis build *.egg-info
