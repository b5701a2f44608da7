# The README's two commands are `make demo` and `make test`; both go through `make setup`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast lint demo bench results results-real calibrate clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[sumo,test,cluster]'
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy sammp_ext lanes

test: setup lint
	$(BIN)/python -m pytest -q

# The unit tests without the end-to-end ones (pytest -m "not slow"): under a minute.
test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

demo: setup
	$(BIN)/sammp-ext demo

# docs/results.md: base and lane models on two SUMO scenarios, about 25 min of one CPU thread
# per model (`make -j2 results` does both scenarios at once). Re-running resumes a killed
# training run and skips what is done.
RESULTS := merge ngsim-like
results: $(foreach s,$(RESULTS),results/$(s)/evaluation.md)

results/%/cache/manifest.json: configs/results/%.toml | setup
	$(BIN)/sammp-ext simulate --config $< --out results/$*/simulation --quiet
	$(BIN)/sammp-ext prepare --config $< --quiet

results/%/evaluation.md: configs/results/%.toml results/%/cache/manifest.json
	$(BIN)/sammp-ext train $< --out results/$*/runs/base --resume
	$(BIN)/sammp-ext train $< --set model.lanes=true --out results/$*/runs/lane --resume
	$(BIN)/sammp-ext evaluate results/$*/runs/base results/$*/runs/lane \
		--data results/$*/cache --baseline cv --trajectories --group ego --group all \
		--threads 1 --quiet > $@.tmp
	mv $@.tmp $@

# docs/results.md, "Real NGSIM": tiny models trained on the calibrated simulation, on the
# shared real NGSIM subset, and both (fine-tuned), 3 seeds each, scored on the real test split
# (about 40 min on 2 cores; re-running reuses what is done). Needs ../shared/data.
results-real: setup
	$(BIN)/sammp-ext transfer configs/results/real_us101.toml --jobs 2

# configs/calibrated/us101.toml: the US-101 scenario calibrated against the shared real subset
# (200 trials, each 3 seeds x 10 min of traffic: about 75 min on 2 cores; a rerun resumes).
calibrate: setup
	$(BIN)/sammp-ext calibrate --scenario us101 --real ../shared/data/ngsim/us101-partial/tracks.csv \
		--real-source tracks --real-hz 10 --trials 200 --repeats 3 --thin 12 --seconds 600 --jobs 2 \
		--set simulation.warmup_s=240 --set lanes.lane_width_m=3.5 --out data/calibration/us101.toml

bench: setup
	$(BIN)/python benchmarks/data_pipeline.py

clean:
	rm -rf $(VENV) build *.egg-info
