# Quick start: `make demo` (collect → fit CCM → evaluate on the embedded default), `make test`.
SHELL := /bin/bash
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
PY := .venv/bin/python

.PHONY: setup demo test test-all lint bench
setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m zoo.demo

test: setup
	$(PY) -m pytest -q

test-all: setup
	$(PY) -m pytest -q -m "slow or not slow"

lint: setup
	.venv/bin/ruff check zoo tests bench

bench: setup
	$(PY) bench/env_throughput.py
	$(PY) bench/train_throughput.py
	$(PY) bench/compensate_latency.py
	$(PY) bench/rl_throughput.py --run runs/demo/ccm
