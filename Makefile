# Shadow light fields: sample -> builddb -> reconstruct (see README.md).
#
#   make            build bin/sample, bin/builddb, bin/reconstruct and tools
#   make demo       install missing packages, build, render the grid scene
#   make test       install missing packages, build, run all tests
#
# One set of flags for every target. WERROR=1 (CI) turns warnings into errors.

CXX      ?= g++
OPT      ?= -O2 -march=x86-64-v2
WARN     := -Wall -Wextra -Wpedantic -Wshadow -Wno-missing-field-initializers
ifeq ($(WERROR),1)
WARN     += -Werror
endif
# -isystem: warnings in third-party headers are not ours to fix.
EXR_CFLAGS := $(patsubst -I%,-isystem %,$(shell pkg-config --cflags OpenEXR 2>/dev/null))
EXR_LIBS   := $(shell pkg-config --libs OpenEXR 2>/dev/null)
CXXFLAGS ?=
CXXFLAGS += -std=c++17 $(OPT) -g $(WARN) -pthread -MMD -MP -Iformats $(EXR_CFLAGS) $(EXTRA_CXXFLAGS)
LDFLAGS  += -pthread $(EXTRA_LDFLAGS)

BUILD ?= build
BIN   ?= bin

FORMATS_SRC := formats/io.cpp formats/light.cpp formats/samples.cpp formats/raydb.cpp formats/exr.cpp formats/depthbounds.cpp formats/consistency.cpp
SAMPLE_SRC  := sample/scene.cpp sample/meshio.cpp sample/tracer.cpp sample/sequence.cpp
BUILDDB_SRC := builddb/build.cpp
RECON_SRC   := reconstruct/filtershape.cpp reconstruct/gatherindex.cpp reconstruct/estimator.cpp \
               reconstruct/planesplat.cpp reconstruct/pixelplan.cpp reconstruct/tilegather.cpp \
               reconstruct/nearfield.cpp reconstruct/detect.cpp reconstruct/axisaligned.cpp \
               reconstruct/lattice.cpp reconstruct/reconstruct.cpp
TOOLS_SRC   := tools/imagetools.cpp
TEST_SRC    := $(wildcard tests/*_test.cpp)

obj = $(patsubst %.cpp,$(BUILD)/%.o,$(1))

FORMATS_LIB := $(BUILD)/libslfformats.a
SAMPLE_LIB  := $(BUILD)/libslfsample.a
BUILDDB_LIB := $(BUILD)/libslfbuilddb.a
RECON_LIB   := $(BUILD)/libslfreconstruct.a
TOOLS_LIB   := $(BUILD)/libslftools.a

LIBS_EMBREE := -lembree3 -ltbb
LIBS_COMMON := $(EXR_LIBS) -ltbb -ldeflate

PROGRAMS := $(BIN)/sample $(BIN)/builddb $(BIN)/reconstruct $(BIN)/slf-compare $(BIN)/slf-png $(BIN)/slf-check

.PHONY: all demo report bench bench-depthbounds test test-sanitize test-python test-outside test-interop test-analytic test-mutants python-env fuzz fuzz-build check-deps clean tests-build
all: $(PROGRAMS)

$(BUILD)/%.o: %.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -c $< -o $@

# The estimator's kernels (estimator.cpp, planesplat.cpp) vectorize only where float compares may not trap
# (nothing here reads floating-point exception flags).
$(BUILD)/reconstruct/estimator.o $(BUILD)/reconstruct/planesplat.o $(BUILD)/formats/light.o: CXXFLAGS += -O3 -fno-trapping-math
# The irradiance sum's AVX2 clone must give the baseline's bits (no fused
# multiply-adds): the shaded image is the same on every x86-64 CPU.
$(BUILD)/formats/light.o: CXXFLAGS += -ffp-contract=off

# Tests reach into every stage's modules.
$(BUILD)/tests/%.o: tests/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -Isample -Ibuilddb -Ireconstruct -Itools -c $< -o $@

$(FORMATS_LIB): $(call obj,$(FORMATS_SRC))
	@mkdir -p $(dir $@); rm -f $@; ar rcs $@ $^
$(SAMPLE_LIB): $(call obj,$(SAMPLE_SRC))
	@mkdir -p $(dir $@); rm -f $@; ar rcs $@ $^
$(BUILDDB_LIB): $(call obj,$(BUILDDB_SRC))
	@mkdir -p $(dir $@); rm -f $@; ar rcs $@ $^
$(RECON_LIB): $(call obj,$(RECON_SRC))
	@mkdir -p $(dir $@); rm -f $@; ar rcs $@ $^
$(TOOLS_LIB): $(call obj,$(TOOLS_SRC))
	@mkdir -p $(dir $@); rm -f $@; ar rcs $@ $^

$(BIN)/sample: $(BUILD)/sample/main.o $(SAMPLE_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_EMBREE) $(LIBS_COMMON) -lgmp
$(BIN)/builddb: $(BUILD)/builddb/main.o $(BUILDDB_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON)
$(BIN)/reconstruct: $(BUILD)/reconstruct/main.o $(RECON_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON)
$(BIN)/slf-compare: $(BUILD)/tools/compare.o $(TOOLS_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON) -lpng
$(BIN)/slf-png: $(BUILD)/tools/png.o $(TOOLS_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON) -lpng
$(BIN)/slf-check: $(BUILD)/tools/check.o $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON)

# One test binary for all unit tests (gtest), like pbrt.
tests-build: $(BIN)/unit_tests
$(BIN)/unit_tests: $(call obj,$(TEST_SRC)) $(SAMPLE_LIB) $(BUILDDB_LIB) $(RECON_LIB) $(TOOLS_LIB) $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ -lgtest -lgtest_main $(LIBS_EMBREE) $(LIBS_COMMON) -lpng -lgmp

# Candidate indexes for the per-receiver depth bounds (docs/DEPTHBOUNDS.md):
# build and query times, tightness against exact bounds, neighbour jumps.
# Needs libflann-dev and liblz4-dev besides the build's packages; not part of
# `make test`. BENCH_DIR holds the sample files it makes (out/bench).
BENCH_DIR ?= out/bench
BENCH_SCENES ?= grids:512 funnel:512 foliage:256
$(BIN)/bench_depthbounds: $(BUILD)/tests/bench_depthbounds.o $(FORMATS_LIB)
	@mkdir -p $(BIN); $(CXX) $(LDFLAGS) $^ -o $@ $(LIBS_COMMON) -llz4 -lgmp
bench-depthbounds: check-deps
	@test -f /usr/include/flann/flann.hpp || { echo "bench-depthbounds needs: apt-get install -y libflann-dev liblz4-dev"; exit 1; }
	@$(MAKE) --no-print-directory $(BIN)/sample $(BIN)/bench_depthbounds
	@mkdir -p $(BENCH_DIR)
	@set -e; specs=; for sr in $(BENCH_SCENES); do s=$${sr%%:*}; r=$${sr##*:}; \
		b=$(BENCH_DIR)/$$s$$r; \
		[ -f $$b.s.bin ] || $(BIN)/sample scenes/$$s.toml --resolution $${r}x$$r --spp 1 --receivers $$b.r.exr \
			--samples $$b.s.bin -q; \
		specs="$$specs $$s-$$r=$$b.s.bin:$$b.r.exr"; done; \
	$(BIN)/bench_depthbounds $$specs

# The pipeline's times and peak memory (issue 10): grids and foliage at
# 1024x1024, 1 to 16 spp, against sample --mc 16, and the scaling with the
# resolution. Prints figures, asserts nothing; about 15 minutes.
bench: check-deps
	@$(MAKE) --no-print-directory all
	BIN=$(BIN) bash tests/bench.sh

check-deps:
	@bash tests/install_deps.sh

demo: check-deps
	@$(MAKE) --no-print-directory all
	@bash tests/demo.sh $(if $(RESOLUTION),$(RESOLUTION),512x512)

test: check-deps
	@$(MAKE) --no-print-directory all $(BIN)/unit_tests
	$(BIN)/unit_tests
	bash tests/cli_test.sh
	bash tests/e2e_test.sh
	bash tests/hard_cases_test.sh
	bash tests/failure_cases_test.sh
	bash tests/invariance_test.sh
	@$(MAKE) --no-print-directory test-python test-analytic test-outside test-interop

# The parallel-plane scene against its exact convolution (a reference that
# is not our tracer), for sample --mc and the filter.
test-analytic: check-deps python-env
	@$(MAKE) --no-print-directory all
	PYTHON=$(PYENV)/bin/python bash tests/analytic_test.sh

# Mutation check of the accuracy tests: each deliberately broken stage or
# option must make them fail (about 15 minutes; not part of `make test`).
test-mutants: check-deps python-env
	@$(MAKE) --no-print-directory all
	PYTHON=$(PYENV)/bin/python bash tests/mutants.sh

# The Python formats package (formats/python) and the Mitsuba 3 adapter
# (adapters/mitsuba), in a virtual environment of their own.
PYENV ?= build/pyenv
$(PYENV)/.ready: tests/install_python_deps.sh formats/python/pyproject.toml
	bash tests/install_python_deps.sh $(PYENV)
python-env: $(PYENV)/.ready
test-python: check-deps python-env
	@$(MAKE) --no-print-directory all
	$(PYENV)/bin/python -m pytest -q -p no:cacheprovider formats/python/tests tools/report

# Speed against error on every scene (issue 3): report/REPORT.md, results.csv
# and pictures. The Monte Carlo references are cached in report/cache.
report: check-deps python-env
	@$(MAKE) --no-print-directory all
	$(PYENV)/bin/python tools/report/report.py --resolution $(if $(RESOLUTION),$(RESOLUTION),256x256)
# Files from an outside writer with the mistakes writers make (issue 11).
test-outside: check-deps python-env
	@$(MAKE) --no-print-directory all
	PYTHON=$(PYENV)/bin/python bash tests/outside_test.sh
test-interop: check-deps python-env
	@$(MAKE) --no-print-directory all
	PYTHON=$(PYENV)/bin/python bash tests/interop_test.sh

# The whole suite once under AddressSanitizer and UndefinedBehaviorSanitizer,
# in its own build and bin folders (run by .ci/run).
SANITIZE := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined
# Under the sanitizers, the unit tests but the two slowest accuracy checks
# (34 of the suite's 70 s there): they run the same gather, table and layer
# code as the others at more rays, and `make test` runs them unsanitized.
SANITIZE_SKIP := -FilterTables.TwoLayersAsAccurateAsTheGatherAndFalling:FilterFlatland.DepthLayersBeatOneWideWedge
test-sanitize: check-deps
	@$(MAKE) --no-print-directory BUILD=build-asan BIN=bin-asan OPT=-O1 EXTRA_CXXFLAGS="$(SANITIZE)" \
		EXTRA_LDFLAGS="$(SANITIZE)" all bin-asan/unit_tests
	UBSAN_OPTIONS=print_stacktrace=1 bin-asan/unit_tests --gtest_filter=$(SANITIZE_SKIP)
	BIN=bin-asan bash tests/cli_test.sh
	BIN=bin-asan E2E_CONVERGENCE=0 bash tests/e2e_test.sh
	BIN=bin-asan bash tests/hard_cases_test.sh

# libFuzzer harnesses (clang) for the four readers of untrusted input, and a
# bounded run of each from tests/data/fuzz/corpus, after replaying every kept
# finding in tests/data/fuzz/regressions (run by .ci/run).
FUZZ_CXX ?= clang++-14
FUZZ_SANITIZE := -fsanitize=address,undefined -fno-omit-frame-pointer
FUZZ_SECONDS ?= 15
FUZZ_TARGETS := samples raydb receivers scene
fuzz-build: check-deps
	@$(MAKE) --no-print-directory BUILD=build-fuzz BIN=bin-fuzz CXX=$(FUZZ_CXX) OPT="-O1" \
		EXTRA_CXXFLAGS="-fsanitize=fuzzer-no-link $(FUZZ_SANITIZE)" build-fuzz/libslfformats.a build-fuzz/libslfsample.a
	@mkdir -p bin-fuzz
	@set -e; i=0; for t in $(FUZZ_TARGETS); do i=$$((i + 1)); \
		echo "fuzz harness $$t"; \
		$(FUZZ_CXX) -std=c++17 -O1 -g $(FUZZ_SANITIZE) -fsanitize=fuzzer -Iformats -Isample $(EXR_CFLAGS) \
			-DFUZZ_TARGET=$$i tests/fuzz/fuzz_readers.cpp build-fuzz/libslfsample.a build-fuzz/libslfformats.a \
			-o bin-fuzz/fuzz_$$t $(LIBS_EMBREE) $(LIBS_COMMON) -lgmp; \
	done
fuzz: fuzz-build
	bash tests/fuzz/run.sh $(FUZZ_SECONDS) $(FUZZ_TARGETS)

clean:
	rm -rf build bin build-asan bin-asan build-fuzz bin-fuzz out

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
