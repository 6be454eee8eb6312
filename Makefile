# GVHC: `make demo` and `make test` each do all set-up on a fresh machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-done

.PHONY: setup setup-mjlab mjlab-fixtures test demo bench bench-reconstruct bench-train train-gpu clean

setup: $(STAMP)

# Idempotent: reruns only when the pins change. torch goes first and by exact name, so pip takes the
# local CPU wheel instead of a multi-GB CUDA build pulled in by rsl-rl-lib.
$(STAMP): requirements.lock pyproject.toml
	bash scripts/system-deps.sh
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade "pip==26.3"
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(VENV)/bin/gvhc assets fetch --robot g1_29dof
	touch $(STAMP)

# mjlab 1.6.0 in its own venv (it pins mujoco~=3.11 and rsl-rl-lib 5.4.2); its Warp kernels cached under
# the project's cache
MJLAB_VENV := .venv-mjlab
MJLAB_ENV := WARP_CACHE_PATH=$(HOME)/.cache/gvhc/warp CUDA_VISIBLE_DEVICES=
setup-mjlab: $(MJLAB_VENV)/.setup-done

$(MJLAB_VENV)/.setup-done: requirements-mjlab.lock scripts/setup-mjlab.sh
	MJLAB_VENV=$(MJLAB_VENV) bash scripts/setup-mjlab.sh
	touch $@

# tests/fixtures/mjlab: a tracking policy trained and exported by mjlab itself (CPU, ~1 min after the first
# Warp compile) on a short stepping reference, and the observations mjlab computed while playing it
mjlab-fixtures: setup setup-mjlab
	rm -rf out/mjlab-fixture
	$(VENV)/bin/gvhc reference-from-run out/mjlab-fixture/run --stand 0.5 --step 1.0
	$(VENV)/bin/gvhc export-mjlab out/mjlab-fixture/run --out out/mjlab-fixture/mjlab
	$(MJLAB_ENV) $(MJLAB_VENV)/bin/python scripts/mjlab_fixtures.py --motion out/mjlab-fixture/mjlab/motion.npz \
		--out tests/fixtures/mjlab --iterations 2 --num-envs 8 --steps 20

# make test also builds the mjlab venv for the mjlab smoke test; where that fails, the test skips with the
# reason written here rather than the whole suite failing
test: setup
	@rm -f $(MJLAB_VENV).failed
	@$(MAKE) --no-print-directory setup-mjlab || { echo "make setup-mjlab failed (exit $$?) on $$(date -u +%F)" \
		> $(MJLAB_VENV).failed; echo "warning: the mjlab venv was not built; its smoke test will skip"; }
	$(PY) -m pytest -p no:cacheprovider tests

demo: setup
	bash scripts/demo.sh

# the GPU run of issue 19: train the demo's recovered reference with mjlab (GPUS=0, 0,1 or all; empty: the CPU
# path, said plainly), evaluate it in gvhc run on the run's scene_reference.xml, and copy it to policies/ with
# its sidecar (reference sha256, figures) only when accepted; make demo then deploys it for that reference
RUN ?= out/demo/run
GPUS ?= 0
# ENVS empty: 4096 environments on a GPU, 8 on the CPU
ENVS ?=
ITERATIONS ?= 30000
MINUTES ?=
train-gpu: setup setup-mjlab
	$(VENV)/bin/gvhc train-gpu $(RUN) --gpus "$(GPUS)" --iterations $(ITERATIONS) \
		$(if $(ENVS),--num-envs $(ENVS) )$(if $(MINUTES),--max-minutes $(MINUTES) )--command \
		"make train-gpu RUN=$(RUN) GPUS=$(GPUS) ENVS=$(ENVS) ITERATIONS=$(ITERATIONS) MINUTES=$(MINUTES)"

bench: setup
	$(PY) bench/run_all.py

bench-reconstruct: setup
	$(PY) bench/bench_reconstruct.py

# tracking-environment speed, then a CPU training run (at most an hour) and its policy in gvhc run
bench-train: setup
	$(PY) bench/bench_train.py

clean:
	rm -rf $(VENV) out
