# Two commands do all the set-up: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install model clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(VENV)/bin/a2do-slam demo

# The shipped model: render the training and validation drives, train the compact LVIO, export it.
model: $(STAMP)
	$(VENV)/bin/a2do-slam simulate --suite training --frames 150 --seed 0 --camera-scale 0.5 --out data/sim/training
	$(VENV)/bin/a2do-slam simulate --suite validation --frames 100 --seed 500 --camera-scale 0.5 --out data/sim/validation
	$(VENV)/bin/a2do-slam train --config configs/train_compact_lvio.yaml
	$(VENV)/bin/a2do-slam export runs/train/compact_lvio/best.pt frontend/models/a2do_compact_lvio.pt --set rotation_correction=false

clean:
	rm -rf $(VENV) build *.egg-info
