# usv_docking — every command a user types goes through here or the README.
#
#   make test    install what is missing, build, run every test, print a summary
#   make demo    one headless closed-loop docking in the simulator, and its outcome
#   make setup   only the install/build part of `make test`
#   make firmware  the thruster-board firmware (STM32F103RC ELF/BIN + the QEMU build), with sizes
#
# The install steps are stamp files: a second `make test` installs nothing.

SHELL := /bin/bash
ROOT := $(abspath .)
BUILD := $(ROOT)/build
WS := $(BUILD)/ws
# The workspace's package folder holds one link per top-level entry of this
# checkout except build/: a single link to the checkout itself would put the
# workspace inside its own package and loop every tree walk (roslib, rosrun).
PKG_ENTRIES := $(filter-out build,$(notdir $(wildcard $(ROOT)/*)))
VENV := $(ROOT)/.venv
VENV38 := $(ROOT)/.venv38
PY38 ?= $(firstword $(wildcard $(HOME)/.pyenv/versions/3.8*/bin/python3.8) $(shell command -v python3.8 2>/dev/null))
# catkin must see Debian's python3 (not a pyenv shim) first on PATH.
SYS_PATH := /usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
PIP := $(VENV)/bin/pip --disable-pip-version-check -q

.PHONY: all setup links test demo lint clean distclean help bench-sim bench-control bench-logger bench-docking bench-loop bench-viz bench-identify fuzz firmware bench-firmware

all: test

help:
	@sed -n '2,8p' Makefile

setup: $(BUILD)/.apt.stamp $(VENV)/.stamp $(VENV38)/.stamp $(WS)/.stamp

$(BUILD)/.apt.stamp: tools/apt-packages.txt tools/ensure_apt.sh
	@mkdir -p $(BUILD)
	tools/ensure_apt.sh
	@touch $@

$(VENV)/.stamp: requirements/dev.txt requirements/constraints.txt $(BUILD)/.apt.stamp
	@echo "setup: virtual environment $(VENV) (Debian python3, system site packages)"
	@test -x $(VENV)/bin/python || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	$(PIP) install -c requirements/constraints.txt -r requirements/dev.txt
	@# imgaug 0.4.0's metadata wants opencv-python (non-headless), which clashes with cv2.
	$(PIP) install --no-deps imgaug==0.4.0
	$(VENV)/bin/python -c "import numpy, cv2, torch, imgaug, rospy, cv_bridge; assert numpy.__version__ == '1.23.5', numpy.__version__"
	@touch $@

# Python 3.8 (the boat's interpreter) for the compatibility check; optional
# where no 3.8 exists, in which case the check reports itself as skipped.
$(VENV38)/.stamp: requirements/py38.txt
	@if [ -n "$(PY38)" ]; then \
	  echo "setup: Python 3.8 environment $(VENV38) from $(PY38)"; \
	  test -x $(VENV38)/bin/python || $(PY38) -m venv $(VENV38); \
	  $(VENV38)/bin/pip --disable-pip-version-check -q install -r requirements/py38.txt; \
	else echo "setup: no python3.8 found: the Python 3.8 check will be skipped"; fi
	@mkdir -p $(VENV38) && touch $@

# The catkin workspace: build/ws/src/usv_docking -> this checkout. cfg/Controller.cfg is
# generated from cascade.CONTROLLER_PARAMS, so a parameter added there rebuilds it.
$(WS)/.stamp: $(VENV)/.stamp package.xml CMakeLists.txt setup.py $(wildcard msg/*.msg) $(wildcard srv/*.srv) $(wildcard action/*.action) $(wildcard cfg/*.cfg) src/usv_docking/control/cascade.py $(wildcard scripts/*) $(wildcard test/rostest/*.test)
	@$(MAKE) --no-print-directory links
	@# catkin regenerates the dynamic_reconfigure code only when the .cfg itself changes.
	@touch cfg/Controller.cfg
	cd $(WS) && PATH=$(SYS_PATH) catkin_make -DPYTHON_EXECUTABLE=$(VENV)/bin/python3 -DCATKIN_ENABLE_TESTING=ON > $(BUILD)/catkin_make.log 2>&1 \
	  || { tail -40 $(BUILD)/catkin_make.log; exit 1; }
	@echo "setup: catkin workspace built in $(WS) (log: build/catkin_make.log)"
	@touch $@

links:
	@if [ -L $(WS)/src/usv_docking ]; then rm $(WS)/src/usv_docking; fi
	@mkdir -p $(WS)/src/usv_docking
	@for f in $(PKG_ENTRIES); do ln -sfn $(ROOT)/$$f $(WS)/src/usv_docking/$$f; done
	@find $(WS)/src/usv_docking -maxdepth 1 -xtype l -delete

# Everything: lint, the Python 3.8 check, library pytest, rostest — one pytest
# session, so the last line is its "N passed, N failed" summary.
test: setup links
	tools/run_tests.sh $(TEST_ARGS)

# The docking demo: the shipped NDPE model (models/ndpe.pt) looks at the simulated
# fisheye and drives the loop. DEMO_ESTIMATOR=oracle takes the dock estimates from
# the simulator's ground truth plus noise instead (perception separated from control).
DEMO_ESTIMATOR ?= ndpe
# RVIZ=1 shows it in rviz (config/docking.rviz) while it runs. The run's bag and its docking
# report (docking_report) go to build/demo/; the last line printed names the report's PNG.
RVIZ ?=
DEMO_SAYS_ndpe := (the shipped model models/ndpe.pt on the simulated fisheye)
DEMO_SAYS_oracle := (simulator ground truth + noise)
demo: setup links
	@echo "demo: estimator $(DEMO_ESTIMATOR) $(DEMO_SAYS_$(DEMO_ESTIMATOR))"
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home rosrun usv_docking docking_trial --estimator $(DEMO_ESTIMATOR) --seed 5 --start 6.0 1.5 0.6$(if $(RVIZ), --rviz) \
	  --report $(BUILD)/demo/docking_report.png

# Benchmarks: JSON under bench/results/, one summary line last.
bench-sim: setup links
	source tools/env.sh && python bench/bench_sim.py

bench-control: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_control.py

bench-logger: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_logger.py

# What the operator's view costs (rviz markers, camera overlay): bench/results/viz.json.
bench-viz: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_viz.py $(BENCH_ARGS)

bench-docking: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_docking.py $(BENCH_ARGS)

# The docking loop as a library (no ROS, faster than real time): dev and heldout start sets, oracle and the
# NDPE's measured statistics; the library_loop section of bench/results/docking.json.
bench-loop: setup links
	source tools/env.sh && python bench/bench_loop.py $(BENCH_ARGS)

# identify on a step test recorded in the simulator against its true values: bench/results/identify.json,
# docs/img/identify_fit.png; exit 1 when alpha/beta or the thrust curve misses by more than 10 %.
bench-identify: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_identify.py $(BENCH_ARGS)

# Seeded, bounded fuzz targets of every input boundary (issue 21): bench/results/fuzz.json, exit 1 if a bar fails.
fuzz: setup links
	source tools/env.sh && python -m usv_docking.fuzz --output bench/results/fuzz.json

# The estimators side by side on the fixed held-out frame set (made once, 56 scenes never
# trained on), plus ndpe_node's speed on the rendered feed: bench/results/ndpe.json.
.PHONY: bench-ndpe bench-ndpe-node ndpe-heldout ndpe-model
KP := $(BUILD)/kp
ndpe-heldout: $(BUILD)/ndpe_heldout.npz
$(BUILD)/ndpe_heldout.npz: | setup
	source tools/env.sh && python scripts/ndpe_keypoint_data heldout $@

bench-ndpe: setup links $(BUILD)/ndpe_heldout.npz
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_ndpe.py $(BENCH_ARGS)

# ndpe_node end to end on the simulator's 30 Hz fisheye, per backbone (+ models/ndpe.pt).
bench-ndpe-node: setup links
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_ndpe_node.py $(BENCH_ARGS)

# The shipped keypoint model from scratch: 240 training and 72 development scenes rendered
# (~25 min on 2 cores), then 70 minutes of training, resumable (NDPE_TRAIN_ARGS=--resume).
ndpe-model: setup
	@mkdir -p $(KP)
	source tools/env.sh && for i in 0 1 2 3; do test -f $(KP)/train$$i.npz || python scripts/ndpe_keypoint_data train \
	  $(KP)/train$$i.npz --scenes 60 --first-scene $$((60 * i)); done
	source tools/env.sh && for i in 0 1 2; do test -f $(KP)/dev$$i.npz || python scripts/ndpe_keypoint_data dev \
	  $(KP)/dev$$i.npz --scenes 24 --first-scene $$((24 * i)); done
	source tools/env.sh && python scripts/ndpe_train_keypoints $(KP)/train0.npz $(KP)/train1.npz $(KP)/train2.npz \
	  $(KP)/train3.npz --dev $(KP)/dev0.npz $(KP)/dev1.npz $(KP)/dev2.npz --out $(KP)/ndpe_keypoints.pt --minutes 70 $(NDPE_TRAIN_ARGS)
	@echo "ndpe-model: $(KP)/ndpe_keypoints.pt (loss curve $(KP)/ndpe_keypoints_loss.png)"

# Thruster-board firmware (docs/firmware.md): Debian's arm-none-eabi-gcc, no network step.
firmware: $(BUILD)/.apt.stamp
	@$(MAKE) --no-print-directory -C firmware O=$(BUILD)/firmware

# The firmware in QEMU behind controller_node's serial link: bench/results/firmware.json.
bench-firmware: setup links firmware
	source tools/env.sh && ROS_HOME=$(BUILD)/ros_home python bench/bench_firmware.py $(BENCH_ARGS)

lint: $(VENV)/.stamp
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(WS)/build $(WS)/devel $(WS)/.stamp

distclean:
	rm -rf $(BUILD) $(VENV) $(VENV38)
