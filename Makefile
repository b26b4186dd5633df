# Everything a fresh machine needs, idempotently: `make run` (the chapter check) and `make test`.
# Native libraries go into the git-ignored .native/ folder; the binary finds them by rpath.

PYTHON     ?= python3.11
NATIVE     := $(CURDIR)/.native
MUJOCO_LIB := $(NATIVE)/mujoco/lib
TORCH_VENV := $(NATIVE)/torch-venv
LEROBOT_VENV := $(NATIVE)/lerobot-venv
RERUN_VENV := $(NATIVE)/rerun-venv
# The rerun CLI that reads our .rrd files: the same version as the rerun crate in Cargo.toml.
RERUN_VERSION := $(shell sed -n 's/^rerun = .*version = "=\([0-9.]*\)".*/\1/p' Cargo.toml)
MIRROR     ?= $(if $(COURSE_CHECK_MIRROR),$(COURSE_CHECK_MIRROR),$(abspath ../shared/menagerie))
BIN        := target/release/course-check
CARGO      ?= cargo

export MUJOCO_DYNAMIC_LINK_DIR := $(MUJOCO_LIB)
export LIBTORCH := $(TORCH_VENV)/lib/python3.11/site-packages/torch

.PHONY: all native build run test test-build fuzz lerobot rerun chromium bench wallclock clean-native fmt lint

all: build

## Native pieces --------------------------------------------------------------------------

# MuJoCo 3.17.0: only the shared library out of the PyPI wheel, plus the unversioned link name.
$(MUJOCO_LIB)/libmujoco.so:
	@mkdir -p $(NATIVE)/wheels $(MUJOCO_LIB)
	$(PYTHON) -m pip download --quiet --no-deps mujoco==3.17.0 -d $(NATIVE)/wheels
	cd $(MUJOCO_LIB) && $(PYTHON) -c "import zipfile,glob,sys; w=sorted(glob.glob('$(NATIVE)/wheels/mujoco-3.17.0-*.whl'))[0]; z=zipfile.ZipFile(w); open('libmujoco.so.3.17.0','wb').write(z.read('mujoco/libmujoco.so.3.17.0'))"
	ln -sf libmujoco.so.3.17.0 $(MUJOCO_LIB)/libmujoco.so

# libtorch 2.13.0 for tch 0.26: the torch wheel without its CUDA stack, plus the two CUDA
# runtime libraries libtorch_cuda.so links against.
$(TORCH_VENV)/.done:
	rm -rf $(TORCH_VENV)
	$(PYTHON) -m venv $(TORCH_VENV)
	$(TORCH_VENV)/bin/pip install --quiet --no-deps torch==2.13.0
	$(TORCH_VENV)/bin/pip install --quiet filelock typing-extensions sympy networkx jinja2 fsspec 'setuptools>=77.0.3'
	$(TORCH_VENV)/bin/pip install --quiet --no-deps nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
	touch $@

native: $(MUJOCO_LIB)/libmujoco.so $(TORCH_VENV)/.done

# The real lerobot, for interop tests only.
$(LEROBOT_VENV)/.done:
	rm -rf $(LEROBOT_VENV)
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install --quiet lerobot==0.4.4
	touch $@

# onnxruntime, for the exported policy's interop test. Its own stamp, so a venv made before
# it was needed gets it too.
$(LEROBOT_VENV)/.onnxruntime: $(LEROBOT_VENV)/.done
	$(LEROBOT_VENV)/bin/pip install --quiet onnxruntime==1.31.1
	touch $@

# mujoco's Python bindings (the same MuJoCo as the Rust side), for the Python loop that
# `course-check bench` times side by side (tests/bench_loop.py).
$(LEROBOT_VENV)/.mujoco: $(LEROBOT_VENV)/.done
	$(LEROBOT_VENV)/bin/pip install --quiet mujoco==3.17.0
	touch $@

lerobot: $(LEROBOT_VENV)/.done $(LEROBOT_VENV)/.onnxruntime $(LEROBOT_VENV)/.mujoco

# The rerun CLI (PyPI rerun-sdk), for the test that opens `run --rerun` recordings. Only the
# wheel: its `rerun` script runs the bundled binary and needs no numpy/pyarrow. The stamp
# names the version, so bumping the crate reinstalls the CLI.
$(RERUN_VENV)/.done-$(RERUN_VERSION):
	@test -n "$(RERUN_VERSION)" || { echo "no rerun version in Cargo.toml" >&2; exit 1; }
	rm -rf $(RERUN_VENV)
	$(PYTHON) -m venv $(RERUN_VENV)
	$(RERUN_VENV)/bin/pip install --quiet --no-deps rerun-sdk==$(RERUN_VERSION)
	touch $@

rerun: $(RERUN_VENV)/.done-$(RERUN_VERSION)

# Debian's Chromium and its driver, for the page's browser test.
chromium:
	@command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; }

## Build, run, test -----------------------------------------------------------------------

build: native
	$(CARGO) build --release

run: build
	$(BIN) ch5.8 --mirror "$(MIRROR)"

# The test suite, then what course CI runs: the region fingerprints, the chapter's claims
# over five seeds and the page rendered from that report. The first time, the build runs
# beside the downloads (lerobot's venv alone unpacks 8.5 GB of torch and CUDA wheels). Fuzzing
# is `make fuzz`, not part of this: the fuzz crate's instrumented build took 20 minutes alone
# on a 2-core Xeon, for 15 s of fuzzing per target, and CI has 90. `cargo test` builds the
# binary too (with the tests' feature set), so the steps after it reuse that build instead of
# compiling every crate a second time. Two test threads on two cores: each test's runs get
# one core (COURSE_CHECK_CORES), so training's second lane never fights the other test for
# it; the tests that need two cores say so.
test: native
	$(MAKE) --no-print-directory -j4 test-build lerobot rerun chromium
	COURSE_CHECK_MIRROR="$(MIRROR)" COURSE_CHECK_LEROBOT_PYTHON=$(LEROBOT_VENV)/bin/python \
	  COURSE_CHECK_RERUN=$(RERUN_VENV)/bin/rerun COURSE_CHECK_CORES=1 \
	  $(CARGO) test --release --no-fail-fast -- --test-threads=2
	$(BIN) regions
	$(BIN) ch5.8 --mirror "$(MIRROR)" --out out/ch5.8
	$(BIN) page ch5.8 --report out/ch5.8 --out site

test-build: native
	$(CARGO) test --release --no-run

# Longer fuzzing, with the targets fully optimised: `FUZZ_OPT_LEVEL=3 make fuzz FUZZ_SECONDS=600`.
FUZZ_SECONDS ?= 15
fuzz: native
	tests/fuzz/run.sh all $(FUZZ_SECONDS)

# Measure this machine's tier and update chapters/ch5.8_real_loop/wallclock.csv.
wallclock: build
	$(BIN) ch5.8 --mirror "$(MIRROR)" --out out/ch5.8 --record-wallclock

bench: build
	$(BIN) bench --mirror "$(MIRROR)" --check-seeds 0,1,2,3,4

fmt:
	$(CARGO) fmt --all

lint: native
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --all-targets -- -D warnings

clean-native:
	rm -rf $(NATIVE)
