# `make demo` and `make test` work on a fresh clone: both create .venv when it is missing and install into it.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)

.PHONY: demo test install clean bench

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch is pinned to the CPU build on disk; installing it first keeps any later resolver from pulling CUDA.
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[torch,jax,rl,bench,dev,mo,lsp,tensorboard,export,sweep]'
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/fplc check specs/pendulum.fpl
	$(BIN)/fplc bound specs/pendulum.fpl --y 0.9
	$(BIN)/fplc train specs/pendulum.fpl --env Pendulum-v1 --steps 10000 --seed 0

# -n auto: one pytest-xdist worker per CPU. On the 2-core AMD EPYC kind the suite took 575 s of wall time this way,
# 1090 s in one process (with a benchmark run beside it); --durations names the slowest tests in CI's log.
test: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -n auto --durations=15

bench: $(STAMP)
	$(BIN)/python benchmarks/compile_speed.py

clean:
	rm -rf $(VENV) build *.egg-info
