# Two commands do all the set-up: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install model variants clean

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
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio.pt --config configs/train_compact_lvio.yaml

# The VIO, LIO and ablation models (Table I and III): each fine-tuned from the shipped LVIO for
# 3 epochs on the same drives (`make model` first), stored in float16, then calibrated.
FINETUNE = --init frontend/models/a2do_compact_lvio.pt
ABLATION_SCHEDULE = --set training.epochs=3 --set training.warmup_epochs=0 --set training.lr=3e-4 --set training.tau_start=0.5
variants: $(STAMP)
	for v in vio lio; do \
	  $(VENV)/bin/a2do-slam train --config configs/train_compact_$$v.yaml $(FINETUNE) && \
	  $(VENV)/bin/a2do-slam export runs/train/compact_$$v/best.pt frontend/models/a2do_compact_$$v.pt --set rotation_correction=false --half && \
	  $(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_$$v.pt --config configs/train_compact_$$v.yaml || exit 1; \
	done
	for a in base tf sf; do \
	  $(VENV)/bin/a2do-slam train --config configs/train_compact_lvio.yaml $(FINETUNE) $(ABLATION_SCHEDULE) \
	    --set training.ablation=$$a --set training.out_dir=runs/train/compact_lvio_$$a && \
	  $(VENV)/bin/a2do-slam export runs/train/compact_lvio_$$a/best.pt frontend/models/a2do_compact_lvio_$$a.pt --set rotation_correction=false --half && \
	  $(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio_$$a.pt --config configs/train_compact_lvio.yaml || exit 1; \
	done

clean:
	rm -rf $(VENV) build *.egg-info
