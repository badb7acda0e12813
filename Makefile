# Two commands do all the set-up: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install model variants fused clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(VENV)/bin/a2do-slam demo

# Exported models take the gyro's rotation and the LiDAR's translation without the network's
# corrections (which measured worse; see the README), so their covariance scale is refitted;
# models with the LiDAR or the camera prior also get its sigma, fitted on the training drives (the
# prior's own errors, frontend.prior_sigma).
PRIORS_AS_THEY_ARE = --set rotation_correction=false --set translation_correction=false
PRIOR_SIGMA = --refit-scale --fit-prior-sigma
# The shipped LVIO and LIO take the LiDAR prior's one-neighbour rule and leave out the returns
# nearer than 8 m, or fewer where that would leave fewer than 15000 (trained with the strict rule
# and every return; "The LiDAR prior's near returns" in docs/frontend.md); the fused LVIO, made from
# the LVIO, keeps the strict rule it shipped with.
NEAR_RETURNS = --set lidar_prior_neighbours=one --set lidar_prior_min_range_m=8.0 --set lidar_prior_min_range_keep=15000
STRICT_RULE = --set lidar_prior_neighbours=all --set lidar_prior_min_range_m=0.0 --set lidar_prior_min_range_keep=0
# The shipped LVIO and LIO also probe whether each scan saw the forward motion (the alignment solved
# again from 0.3 m further ahead) and its LiDAR sigma reads what the probe found, fitted on the
# training drives with the degraded ones and the dense-fog severity suite as well ("The LiDAR
# prior's forward probe" in docs/frontend.md).
PROBE = --set lidar_prior_probe_shift_m=0.3
PROBE_SIGMA = --config configs/train_compact_lvio_prior_observability.yaml --fit-prior-sigma --sigma-features observability --refit-scale
# ... and count a step whose LiDAR alignment failed (a scan rain or a cover emptied of surfaces)
# as one without the LiDAR, an inference switch ("The LiDAR where rain breaks it" in docs/frontend.md).
DROP_FAILED_SCANS = --set drop_failed_lidar_prior=true

# The shipped model: render the training and validation drives, train the compact LVIO (stage 1),
# fine-tune it with the LiDAR translation prior (stage 2), export and calibrate it; then give it
# the forward probe and refit its LiDAR sigma on the degraded drives too (rendered here); a failed
# LiDAR alignment counts as a missing scan; then the scale of steps without gyro samples (their
# rotation the scans') on the validation drives with their IMU left out; last, the sigma of the
# gyro's rotation, fitted on the gyro's errors there (the LIO, VIO and fused LVIO get it too). Like variants and fused below, it trains from nothing:
# an earlier training in runs/train/ is replaced (train --overwrite).
model: $(STAMP)
	$(VENV)/bin/a2do-slam simulate --suite training --frames 150 --seed 0 --camera-scale 0.5 --out data/sim/training
	$(VENV)/bin/a2do-slam simulate --suite validation --frames 100 --seed 500 --camera-scale 0.5 --out data/sim/validation
	$(VENV)/bin/a2do-slam train --overwrite --config configs/train_compact_lvio.yaml
	$(VENV)/bin/a2do-slam train --overwrite --config configs/train_compact_lvio_prior.yaml --init runs/train/compact_lvio/best.pt
	$(VENV)/bin/a2do-slam export runs/train/compact_lvio_prior/best.pt frontend/models/a2do_compact_lvio.pt $(PRIORS_AS_THEY_ARE) $(NEAR_RETURNS)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio.pt --config configs/train_compact_lvio_prior.yaml $(PRIOR_SIGMA)
	$(VENV)/bin/a2do-slam simulate --suite training-dense-fog --frames 150 --seed 2000 --camera-scale 0.5 --out data/sim/training-dense-fog
	$(VENV)/bin/a2do-slam simulate --suite training-blockage --frames 150 --seed 3000 --camera-scale 0.5 --out data/sim/training-blockage
	$(VENV)/bin/a2do-slam simulate --suite training-dense-fog-severity --frames 100 --seed 4000 --camera-scale 0.5 --out data/sim/training-dense-fog-severity
	$(VENV)/bin/a2do-slam export frontend/models/a2do_compact_lvio.pt frontend/models/a2do_compact_lvio.pt $(PROBE)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio.pt $(PROBE_SIGMA)
	$(VENV)/bin/a2do-slam export frontend/models/a2do_compact_lvio.pt frontend/models/a2do_compact_lvio.pt $(DROP_FAILED_SCANS)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio.pt --config configs/train_compact_lvio_prior.yaml --without-gyro
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio.pt --config configs/train_compact_lvio_prior.yaml --gyro-rotation-sigma

# The VIO, LIO and ablation models (Table I and III): each fine-tuned for 3 epochs on the same
# drives (`make model` first), stored in float16, then calibrated. All start from the shipped LVIO
# (the VIO, which has no LiDAR, ignores its prior's weights and takes the camera's road prior;
# once that prior has a sigma, the VIO takes it where the filter drops the camera but the sigma
# is below the network's own; a step whose road solve failed counts as one without a camera; its
# road prior takes no corner fainter than the camera's noise; up to 20 failed solves after a kept
# camera step take that step's translation again. Calibrated again for the floor. The LIO gets
# the LVIO's forward probe and its sigma, counts a failed LiDAR alignment as a missing scan, and
# has a covariance scale of its own for steps without gyro samples, as the LVIO.)
INIT = frontend/models/a2do_compact_lvio.pt
ABLATION_SCHEDULE = --set training.epochs=3 --set training.warmup_epochs=0
variants: $(STAMP)
	for v in vio lio; do \
	  near=; [ $$v = lio ] && near="$(NEAR_RETURNS)"; \
	  $(VENV)/bin/a2do-slam train --overwrite --config configs/train_compact_$$v.yaml --init $(INIT) && \
	  $(VENV)/bin/a2do-slam export runs/train/compact_$$v/best.pt frontend/models/a2do_compact_$$v.pt $(PRIORS_AS_THEY_ARE) $$near --half && \
	  $(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_$$v.pt --config configs/train_compact_$$v.yaml $(PRIOR_SIGMA) || exit 1; \
	done
	$(VENV)/bin/a2do-slam export frontend/models/a2do_compact_lio.pt frontend/models/a2do_compact_lio.pt --half $(PROBE)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lio.pt $(PROBE_SIGMA)
	$(VENV)/bin/a2do-slam export frontend/models/a2do_compact_lio.pt frontend/models/a2do_compact_lio.pt --half $(DROP_FAILED_SCANS)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lio.pt --config configs/train_compact_lio.yaml --without-gyro
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lio.pt --config configs/train_compact_lio.yaml --gyro-rotation-sigma
	$(VENV)/bin/a2do-slam export frontend/models/a2do_compact_vio.pt frontend/models/a2do_compact_vio.pt \
	  --set visual_prior_rescue=true --set drop_failed_visual_prior=true --set visual_prior_min_corner_eigenvalue=0.0003 \
	  --set bridge_failed_visual_prior_steps=20
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_vio.pt --config configs/train_compact_vio.yaml $(PRIOR_SIGMA)
	$(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_vio.pt --config configs/train_compact_vio.yaml --gyro-rotation-sigma
	for a in base tf sf; do \
	  $(VENV)/bin/a2do-slam train --overwrite --config configs/train_compact_lvio_prior.yaml --init $(INIT) $(ABLATION_SCHEDULE) \
	    --set training.ablation=$$a --set training.out_dir=runs/train/compact_lvio_$$a && \
	  $(VENV)/bin/a2do-slam export runs/train/compact_lvio_$$a/best.pt frontend/models/a2do_compact_lvio_$$a.pt $(PRIORS_AS_THEY_ARE) --half && \
	  $(VENV)/bin/a2do-slam calibrate frontend/models/a2do_compact_lvio_$$a.pt --config configs/train_compact_lvio_prior.yaml $(PRIOR_SIGMA) || exit 1; \
	done

# The fused LVIO: the shipped LVIO's weights given the camera's road prior (with the corner floor)
# as well, its sigma fitted on the training drives; the LiDAR's sigma refitted on those and 24
# degraded ones (dense fog, a blocked cover; rendered unless this simulator rendered them already)
# from the scan's extent too;
# then the two translations weighed by their sigmas (fuse_priors) and the covariance scale
# refitted; then its temporal filter alone fine-tuned with the camera's usage penalty raised (it
# learns to drop the camera where the road prior adds nothing, each decision's gradient the exact
# change of the translation loss between keeping and dropping; its checkpoint the latest epoch
# whose validation error is within two standard errors of the lowest) and the scale refitted again.
# Stored in float16. It leaves out the LVIO's forward probe (its LiDAR sigma reads the scan's extent).
# A failed LiDAR alignment counts as a missing scan and a failed road solve as a missing camera.
FUSED = frontend/models/a2do_compact_lvio_fused.pt
fused: $(STAMP)
	$(VENV)/bin/a2do-slam simulate --suite training-dense-fog --frames 150 --seed 2000 --camera-scale 0.5 --out data/sim/training-dense-fog
	$(VENV)/bin/a2do-slam simulate --suite training-blockage --frames 150 --seed 3000 --camera-scale 0.5 --out data/sim/training-blockage
	$(VENV)/bin/a2do-slam export $(INIT) $(FUSED) --half --set visual_prior=true --set visual_prior_min_corner_eigenvalue=0.0003 $(STRICT_RULE)
	$(VENV)/bin/a2do-slam calibrate $(FUSED) --config configs/train_compact_lvio_prior.yaml --fit-prior-sigma --prior visual
	$(VENV)/bin/a2do-slam calibrate $(FUSED) --config configs/train_compact_lvio_prior_degraded.yaml --fit-prior-sigma --prior lidar --sigma-features extent
	$(VENV)/bin/a2do-slam export $(FUSED) $(FUSED) --set fuse_priors=true --set lidar_prior_probe_shift_m=0.0
	$(VENV)/bin/a2do-slam calibrate $(FUSED) --config configs/train_compact_lvio_prior.yaml --refit-scale
	$(VENV)/bin/a2do-slam train --overwrite --config configs/train_compact_lvio_fused_filter.yaml --init $(FUSED)
	$(VENV)/bin/a2do-slam export runs/train/compact_lvio_fused_filter/best.pt $(FUSED) --half
	$(VENV)/bin/a2do-slam calibrate $(FUSED) --config configs/train_compact_lvio_prior.yaml --refit-scale
	$(VENV)/bin/a2do-slam export $(FUSED) $(FUSED) --half $(DROP_FAILED_SCANS) --set drop_failed_visual_prior=true
	$(VENV)/bin/a2do-slam calibrate $(FUSED) --config configs/train_compact_lvio_prior.yaml --gyro-rotation-sigma

clean:
	rm -rf $(VENV) build *.egg-info
