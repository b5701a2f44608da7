# The README's two commands are `make demo` and `make test`; both go through `make setup`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test lint demo bench results clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[sumo,test]'
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy sammp_ext lanes

test: setup lint
	$(BIN)/python -m pytest -q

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

bench: setup
	$(BIN)/python benchmarks/data_pipeline.py

clean:
	rm -rf $(VENV) build *.egg-info
