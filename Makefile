# diffdrive_ros: `make test` and `make demo` build their own environment from nothing.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -ec
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# Keep DDS on this machine: shared memory only, localhost discovery.
export FASTDDS_BUILTIN_TRANSPORTS := SHM
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONUNBUFFERED := 1
export MPLBACKEND := Agg
# ROS_DOMAIN_ID: the test session and demo each claim a free one of their own
# (diffdrive_ros/tools/local_dds.py) unless it is set.

# tf2_msgs is not on PyPI: tools/build_tf2_msgs.sh builds it from its .msg into TF2_PREFIX with
# the Jazzy build wheels; the tests run with it on the three paths below. The package itself
# does not need it (base_node then logs that /tf is off).
TF2_PREFIX := $(abspath $(VENV))/tf2_msgs
TF2_STAMP := $(TF2_PREFIX)/.built
TF2_ENV := AMENT_PREFIX_PATH=$(TF2_PREFIX):$(abspath $(VENV)) \
	PYTHONPATH=$(TF2_PREFIX)/lib/python3.11/site-packages$${PYTHONPATH:+:$$PYTHONPATH} \
	LD_LIBRARY_PATH=$(TF2_PREFIX)/lib:$(abspath $(VENV))/lib$${LD_LIBRARY_PATH:+:$$LD_LIBRARY_PATH}

.PHONY: venv tf2_msgs tf2-env test test-fast demo demo-fleet demo-world demo-learn calibration-demo rviz-view docs-pictures bench lint clean

venv: $(STAMP)

tf2_msgs: $(TF2_STAMP)

# Built once; a second run finds the stamp and does nothing.
$(TF2_STAMP): tools/build_tf2_msgs.sh $(wildcard tools/tf2_msgs/* tools/tf2_msgs/msg/*) \
		requirements.txt | $(STAMP)
	tools/build_tf2_msgs.sh $(VENV)

# For running tests by hand: make tf2_msgs && eval "$$(make -s tf2-env)"
tf2-env:
	@echo export $(TF2_ENV)

$(STAMP): requirements.txt setup.py package.xml
	@echo '== building $(VENV) (ROS 2 Jazzy wheels from PyPI)'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements.txt 2>&1 | { grep -v "is ignored: it is neither" || true; }
	$(BIN)/python -m pip install -q --no-deps -e .
	@touch $(STAMP)

# Both run the tests in TEST_WORKERS pytest-xdist workers (each a session with a ROS domain of
# its own; the users of a session fixture, such as the one colcon build and the demo runs, share
# a worker: test/conftest.py) and print the 15 slowest tests. TEST_WORKERS=0 runs in-process.
# Four on two cores: many tests wait (on node processes, on a played bag), and three workers left
# part of a core idle (fresh clones back to back: 251 s with -n 3, 223 s with -n 4).
TEST_WORKERS ?= 4
PYTEST := $(TF2_ENV) $(BIN)/python -m pytest test -q -p no:cacheprovider --durations=15 \
	$(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadgroup)

test: $(STAMP) $(TF2_STAMP)
	$(PYTEST)

# The inner loop: everything but the tests marked slow (colcon build, demo runs, live vs replay,
# and any test above about a second).
test-fast: $(STAMP) $(TF2_STAMP)
	$(PYTEST) -m 'not slow'

demo: $(STAMP) $(TF2_STAMP)
	$(TF2_ENV) $(BIN)/demo --out out/demo

demo-fleet: $(STAMP) $(TF2_STAMP)
	$(TF2_ENV) $(BIN)/demo --fleet 12 --out out/demo-fleet

# Eight robots wander in the warehouse for 60 s.
demo-world: $(STAMP) $(TF2_STAMP)
	$(TF2_ENV) $(BIN)/demo --world 8 --out out/demo-world

# Train a policy with numpy in maps/room then the warehouse, drive fleet_node with it through
# policy_node, record and plot (docs/learn.md).
demo-learn: $(STAMP) $(TF2_STAMP)
	$(TF2_ENV) $(BIN)/demo --learn --out out/demo-learn

calibration-demo: $(STAMP)
	$(BIN)/calibration_demo --out out/calibration

# The README's "With RViz" picture: a live run recorded with /tf, drawn with the URDF.
rviz-view: $(STAMP) $(TF2_STAMP)
	$(TF2_ENV) $(BIN)/python tools/rviz_view.py record out/rviz_view/bag --duration 24
	$(TF2_ENV) $(BIN)/python tools/rviz_view.py draw out/rviz_view/bag -o out/rviz_view/rviz_view.png

# The demos write under out/ only; this target runs them and copies their pictures over the
# tracked ones in docs/ (docs/view.png: tools/view_picture.py, which needs node and chromium).
DOCS_PICTURES := out/demo/trajectory.png:docs/trajectory.png \
	out/demo/tracking.png:docs/tracking.png out/demo-fleet/fleet.png:docs/fleet.png \
	out/demo-world/world.png:docs/world_demo.png out/calibration/calibration.png:docs/calibration.png \
	out/rviz_view/rviz_view.png:docs/rviz_view.png out/demo-learn/episodes.png:docs/learn.png \
	out/demo-learn/curve.png:docs/learn_curve.png

docs-pictures: demo demo-fleet demo-world calibration-demo rviz-view demo-learn
	for pair in $(DOCS_PICTURES); do cp "$${pair%%:*}" "$${pair#*:}"; done

bench: $(STAMP)
	$(BIN)/python bench/base_node.py
	$(BIN)/python bench/feedforward.py
	$(BIN)/python bench/replay.py
	$(BIN)/python bench/batch.py
	$(BIN)/python bench/fleet.py

lint: $(STAMP)
	$(BIN)/python -m pytest test/test_lint.py -q -p no:cacheprovider

clean:
	rm -rf $(VENV) out build install log *.egg-info
