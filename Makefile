# Newcomer entry points (see README):  `make demo`  and  `make test`.
# Both set everything up first; re-running skips what is already done.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# Debian packages: native/cross firmware builds, the fuzzer runtime, headless GL for the camera renderer, video.
APT_PACKAGES := build-essential cmake clang libclang-rt-14-dev gcc-arm-none-eabi libnewlib-arm-none-eabi \
                libstdc++-arm-none-eabi-newlib libegl1 libegl-mesa0 libgl1-mesa-dri ffmpeg

.PHONY: setup system-deps demo demo-bus test clean

setup: system-deps $(VENV)/.installed

system-deps:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:" $$missing; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

# torch first, pinned with a torchvision built for it (timm imports torchvision, and PyPI's torchvision
# does not load beside the 2.13.0 CPU wheel). Both releases lie on the dev/CI machines' disk, so nothing
# is downloaded; the package's own range (torch>=2.4,<3) admits these and 2.13.0 alike.
TORCH_PINS ?= torch==2.14.1 torchvision==0.29.1
$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q $(TORCH_PINS)
	$(BIN)/pip install -q -e '.[test]'
	touch $@

# The main job on the simulated robot, as a user would type it: the real firmware on a simulated bus behind
# a pty (terminal 1 in the README) and the bus tools against it (terminal 2); then the whole stack: the
# 19 simulated views, and one `reach` demonstration recorded through the host code, the native firmware
# and the simulated spool motor (the scripted expert at the joystick), summarised from its store.
DEMO_LINK ?= /tmp/panovine-demo-lead
DEMO_OUT  ?= out/demo
demo: setup demo-bus
	rm -rf $(DEMO_OUT)/demo.zarr && mkdir -p $(DEMO_OUT)
	$(BIN)/panovine sim view --task reach --seed 0 --out $(DEMO_OUT)/views.png
	$(BIN)/panovine teleop --robot fullstack --task reach --seed 0 --script expert --episodes 1 --record $(DEMO_OUT)/demo.zarr
	$(BIN)/panovine data info $(DEMO_OUT)/demo.zarr

demo-bus: setup
	@set -e; rm -f $(DEMO_LINK); \
	$(BIN)/panovine firmware-sim --nodes 6 --link $(DEMO_LINK) --quiet & sim=$$!; \
	trap 'kill $$sim 2>/dev/null' EXIT; \
	for i in $$(seq 1200); do [ -e $(DEMO_LINK) ] && break; kill -0 $$sim; sleep 0.1; done; \
	set -x; \
	$(BIN)/panovine bus scan --port $(DEMO_LINK); \
	$(BIN)/panovine bus jog --port $(DEMO_LINK) --node 2 --motor 0 --duty 0.4 --ms 200; \
	$(BIN)/panovine bus jog --port $(DEMO_LINK) --node 2 --motor 0 --duty -0.4 --ms 200; \
	$(BIN)/panovine bus stats --port $(DEMO_LINK) --duration 2; \
	$(BIN)/panovine bus monitor --port $(DEMO_LINK) --duration 2

test: setup
	$(BIN)/python -m pytest

clean:
	rm -rf build .pytest_cache .hypothesis
