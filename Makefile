# Black Lion — see README.md "Quick start".
SHELL := /bin/bash
VENV  ?= .venv
PY    := $(VENV)/bin/python
PROTO_OUT := src
PROTO_STAMP := src/blacklion/v1/.stamp
PROTOS := $(shell find proto -name '*.proto' | sort)
# proto/a/b/x.proto -> src/a/b/x_pb2.py: those folders hold generated code only
GENERATED := $(sort $(patsubst proto/%/,src/%,$(dir $(PROTOS))))
# Debian packages the build needs beyond the machine's base (later: cross-compilers, QEMU, ...)
APT_PACKAGES := openssh-server openssh-client iproute2
# the C++ Delegate library (cpp/): compiler, CMake, ZeroMQ, protobuf, JSON, GoogleTest, formatter
APT_PACKAGES += g++ cmake pkg-config libzmq3-dev cppzmq-dev libprotobuf-dev protobuf-compiler \
  nlohmann-json3-dev libgtest-dev clang-format
# the flight software (fsw/): cross-compilers for PowerPC, ARM (armhf), aarch64, riscv64 and
# sparc64, qemu-user (qemu-ppc, qemu-arm, ...), file
APT_PACKAGES += gcc gcc-powerpc-linux-gnu gcc-arm-linux-gnueabihf gcc-aarch64-linux-gnu \
  gcc-riscv64-linux-gnu gcc-sparc64-linux-gnu qemu-user file
# bare-metal FSW on full-system QEMU (docs/full-system.md): ARM bare-metal gcc and newlib, qemu-system-arm
APT_PACKAGES += gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm
# ... and RISC-V's: qemu-system-riscv32 (qemu-system-misc), bare-metal gcc and picolibc
APT_PACKAGES += qemu-system-misc gcc-riscv64-unknown-elf picolibc-riscv64-unknown-elf
# the ground system (ground/): Java 17 (the JDK: our Yamcs preprocessor is compiled) and Maven for
# Yamcs; gdb-multiarch for the emulated FSW
APT_PACKAGES += openjdk-17-jdk-headless maven gdb-multiarch
# browser tests: Debian's Chromium, driven by Playwright (the machine's Node.js/npm build the viz page)
APT_PACKAGES += chromium
CPP_BUILD := build/cpp
CPP_SOURCES = $(shell find cpp -name '*.hpp' -o -name '*.cpp')
CPP_FORMATTED = $(CPP_SOURCES) $(wildcard examples/polyglot/cpp/*.cpp)  # cpp/.clang-format

.PHONY: setup deps venv proto mdb web cpp bindings bsk-headers cpp-format cpp-format-check fsw yamcs test demo demo-oscillators bench lint clean

setup: deps venv proto mdb web

# the visualization page's JavaScript libraries (three.js, uPlot) from npm, by the lock file;
# again only when package-lock.json is newer than the installed node_modules
VIZ_WEB := src/blacklion/nodes/viz/web
web: $(VIZ_WEB)/node_modules/.installed

$(VIZ_WEB)/node_modules/.installed: $(VIZ_WEB)/package-lock.json $(VIZ_WEB)/package.json
	@command -v npm >/dev/null || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm; }
	cd $(VIZ_WEB) && npm ci --no-audit --no-fund
	touch $@

deps:
	@python3 -c 'import sys, venv; assert sys.version_info >= (3, 11), sys.version' || \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 python3-venv; }
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "apt-get install$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi

$(PY):
	python3 -m venv $(VENV)

venv: $(VENV)/.installed $(VENV)/.pyzmq-system

# reinstall whenever pyproject.toml changes (or the environment is broken). pyzmq is built from
# source (--no-binary, ~20 s, needs deps' compiler and libzmq3-dev), on the system libzmq
PIP_SYSTEM_ZMQ := --no-binary pyzmq
$(VENV)/.installed: pyproject.toml | $(PY) deps
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(PIP_SYSTEM_ZMQ) -e '.[dev]' || { \
	  echo "warning: pyzmq did not build from source; its wheel instead (the tick engine then" \
	    "drives unix links only)" >&2; $(PY) -m pip install -q -e '.[dev]'; }
	touch $@

# pyzmq on the libzmq the compiled modules link, so that the tick engine can drive pyzmq's
# control socket over tcp and ipc (src/blacklion/native.py, shares_libzmq): pyzmq's binary
# wheels carry a libzmq of their own (pyzmq.libs/), so a venv that has one gets it rebuilt
$(VENV)/.pyzmq-system: $(VENV)/.installed
	@$(PY) -c 'import pathlib, sys, zmq; \
	  sys.exit(any(pathlib.Path(zmq.__file__).parents[1].glob("pyzmq.libs/libzmq*")))' || \
	  $(PY) -m pip install -q --force-reinstall --no-deps $(PIP_SYSTEM_ZMQ) \
	    "pyzmq==$$($(PY) -c 'import zmq; print(zmq.__version__)')" || \
	  echo "warning: pyzmq keeps its wheel's libzmq (the tick engine drives unix links only)" >&2
	touch $@

# Generated code: never committed, never edited (protoc writes its own banner).
# proto/blacklion/v1/x.proto -> src/blacklion/v1/x_pb2.py (module blacklion.v1.x_pb2).
proto: $(PROTO_STAMP)

$(PROTO_STAMP): $(PROTOS) $(VENV)/.installed
	-find $(GENERATED) -name '*_pb2.py' -o -name '*_pb2.pyi' 2>/dev/null | xargs -r rm -f
	$(PY) -m grpc_tools.protoc -Iproto --python_out=$(PROTO_OUT) --pyi_out=$(PROTO_OUT) $(PROTOS)
	touch $@

# The ground's XTCE mission database, generated from the FSW datasheet (never committed).
mdb: ground/mdb/blacklion.xml

ground/mdb/blacklion.xml: fsw/datasheet.toml src/blacklion/ground/xtce.py $(VENV)/.installed
	$(PY) -m blacklion.ground.xtce $@

# C++ library, null node, test nodes and GoogleTest tests in build/cpp (incremental), then ctest
# (unit tests and the install + find_package consumer test). The generated protobuf code comes
# from proto/ at build time, into build/cpp/gen.
cpp: deps venv cpp-format-check bsk-headers
	@test -f $(CPP_BUILD)/CMakeCache.txt && grep -q '^Python3_EXECUTABLE:.*$(abspath $(PY))' \
	  $(CPP_BUILD)/CMakeCache.txt || cmake -S cpp -B $(CPP_BUILD) -DPython3_EXECUTABLE=$(abspath $(PY))
	cmake --build $(CPP_BUILD) -j2
	cd $(CPP_BUILD) && ctest --output-on-failure -j2

# Basilisk's payload headers for the spacecraft node's compiled outputs (the bsk wheel has none):
# from the installed version's source distribution on the package index, once per version;
# without them (no network) that module is left out and the node publishes from Python
BSK_HEADERS := build/bsk-headers
bsk-headers: venv
	@$(PY) cpp/tools/fetch_bsk_headers.py $(BSK_HEADERS) || \
	  echo "warning: the spacecraft node publishes from Python (no _basilisk_outputs)" >&2

cpp-format:
	clang-format -i $(CPP_FORMATTED)

cpp-format-check: deps
	clang-format --dry-run --Werror $(CPP_FORMATTED)

# Flight software (fsw/): generate the datasheet header, build native and the cross targets,
# unit tests; and the rate-damping example's FSW and XTCE (docs/bring-your-own-fsw.md).
fsw: deps venv
	$(MAKE) -C fsw PYTHON=$(abspath $(PY))
	$(MAKE) -C examples/rate_damping PYTHON=$(abspath $(PY))

# Yamcs (ground/yamcs/pom.xml): yamcs-core and yamcs-web with their dependencies from Maven
# Central, and our jar (ground/yamcs/src: the packet preprocessor, the command postprocessor),
# into build/yamcs/lib, the classpath the yamcs node starts Yamcs with; again only when the pom
# or our sources change.
YAMCS_LIB := build/yamcs/lib
yamcs: $(YAMCS_LIB)/.stamp

$(YAMCS_LIB)/.stamp: ground/yamcs/pom.xml $(shell find ground/yamcs/src -name '*.java') | deps
	rm -rf $(YAMCS_LIB)
	mvn -q -B -Dstyle.color=never -f ground/yamcs/pom.xml package dependency:copy-dependencies \
	  -DincludeScope=runtime -DoutputDirectory=$(abspath $(YAMCS_LIB))
	cp build/yamcs/target/blacklion-yamcs-*.jar $(YAMCS_LIB)/
	touch $@

# The Delegates of other languages (docs/languages.md), each rebuilt only when its sources
# change (stamp files): the C API's libblacklion.so installed into build/prefix with its
# pkg-config file, the C oscillator built against it, the C++ one against its CMake package,
# the Go module's generated code (protoc-gen-go from the Go module proxy), its tests and the Go
# commands (the oscillator, the null node, zmq4's raw round trip, the async ground, a listener).
BINDINGS := build
PROTOC_GEN_GO_VERSION := v1.36.12
GO_SOURCES = $(shell find bindings/go -name '*.go' -not -path '*/pb/*') bindings/go/go.mod
bindings: $(BINDINGS)/polyglot/c/blacklion-c-oscillator $(BINDINGS)/go/.tested
bindings: $(BINDINGS)/polyglot/cpp/blacklion-cpp-oscillator $(BINDINGS)/polyglot/c-asan/blacklion-c-oscillator
bindings: $(BINDINGS)/rust/.tested $(BINDINGS)/java/.tested

$(BINDINGS)/prefix/.stamp: $(CPP_SOURCES) cpp/include/blacklion/blacklion.h cpp/CMakeLists.txt $(wildcard cpp/cmake/*) | cpp
	cmake --install $(CPP_BUILD) --prefix $(abspath $(BINDINGS)/prefix) > /dev/null
	touch $@

$(BINDINGS)/polyglot/c/blacklion-c-oscillator: $(wildcard examples/polyglot/c/*.c) \
    examples/polyglot/c/CMakeLists.txt $(BINDINGS)/prefix/.stamp
	PKG_CONFIG_PATH=$(abspath $(BINDINGS)/prefix/lib/pkgconfig) \
	  cmake --fresh -S examples/polyglot/c -B $(BINDINGS)/polyglot/c > /dev/null
	cmake --build $(BINDINGS)/polyglot/c

# the same C node with AddressSanitizer, for tests/test_conformance.py's leak check
$(BINDINGS)/polyglot/c-asan/blacklion-c-oscillator: $(wildcard examples/polyglot/c/*.c) \
    examples/polyglot/c/CMakeLists.txt $(BINDINGS)/prefix/.stamp
	PKG_CONFIG_PATH=$(abspath $(BINDINGS)/prefix/lib/pkgconfig) \
	  cmake --fresh -S examples/polyglot/c -B $(BINDINGS)/polyglot/c-asan -DBLACKLION_ASAN=ON > /dev/null
	cmake --build $(BINDINGS)/polyglot/c-asan

$(BINDINGS)/polyglot/cpp/blacklion-cpp-oscillator: examples/polyglot/cpp/oscillator.cpp \
    examples/polyglot/cpp/CMakeLists.txt $(BINDINGS)/prefix/.stamp
	cmake --fresh -S examples/polyglot/cpp -B $(BINDINGS)/polyglot/cpp \
	  -DCMAKE_PREFIX_PATH=$(abspath $(BINDINGS)/prefix) -DCMAKE_BUILD_TYPE=Release > /dev/null
	cmake --build $(BINDINGS)/polyglot/cpp

$(BINDINGS)/go/protoc-gen-go:
	GOBIN=$(abspath $(BINDINGS)/go) go install google.golang.org/protobuf/cmd/protoc-gen-go@$(PROTOC_GEN_GO_VERSION)

bindings/go/pb/.stamp: $(PROTOS) bindings/go/gen.sh $(BINDINGS)/go/protoc-gen-go
	PROTOC_GEN_GO=$(abspath $(BINDINGS)/go/protoc-gen-go) bindings/go/gen.sh
	touch $@

$(BINDINGS)/go/.tested: bindings/go/pb/.stamp $(GO_SOURCES)
	cd bindings/go && test -z "$$(gofmt -l $$(find . -name '*.go' -not -path './pb/*'))" && go vet ./... && go test ./...
	cd bindings/go && for c in oscillator null-node raw-rtt ground listener; do \
	  go build -o $(abspath $(BINDINGS)/go)/blacklion-go-$$c ./cmd/blacklion-go-$$c || exit 1; done
	touch $@

# The Rust crate (bindings/rust): fmt, clippy (if installed), its tests (the shared vectors) and
# its example nodes (the oscillator, a listener, the null node of bench/delegates.py, the async
# ground of tests/test_conformance.py), all in the release profile so that they share one
# build; cargo's own cache in build/rust/target;
# links the system libzmq (bindings/rust/.cargo/config.toml).
RUST_SOURCES = $(shell find bindings/rust -type f -not -path '*/target/*') $(PROTOS)
$(BINDINGS)/rust/.tested: $(RUST_SOURCES)
	cd bindings/rust && export CARGO_TARGET_DIR=$(abspath $(BINDINGS)/rust/target) && \
	  cargo fmt --check && \
	  { ! cargo clippy --version > /dev/null 2>&1 || cargo clippy -q --release --all-targets -- -D warnings; } && \
	  cargo test -q --release && cargo build -q --release --examples
	cp $(addprefix $(BINDINGS)/rust/target/release/examples/blacklion-rust-,oscillator listener null-node ground) $(BINDINGS)/rust/
	touch $@

# The Java module (bindings/java): `mvn install` makes the protobuf classes (protoc from Maven
# Central), runs the JUnit tests (the shared vectors) and installs the jars in the local Maven
# repository (~/.m2); offline (-o) once everything it needs is cached there, online only when
# Maven says an artifact is missing. The example nodes (the oscillator, a listener, an async
# ground, and the null node and JeroMQ's raw round trip of bench/delegates.py: launcher.sh, one
# jar and the jars they run on in lib/) go to build/java.
JAVA_SOURCES = $(shell find bindings/java -type f -not -path '*/target/*') $(PROTOS)
MVN_JAVA := mvn -q -B -Dstyle.color=never -f bindings/java/pom.xml
$(BINDINGS)/java/.tested: $(JAVA_SOURCES)
	mkdir -p $(BINDINGS)/java
	$(MVN_JAVA) -o install > $(BINDINGS)/java/mvn.log 2>&1 || \
	  { grep -q 'in offline mode' $(BINDINGS)/java/mvn.log && \
	    $(MVN_JAVA) install > $(BINDINGS)/java/mvn.log 2>&1; } || \
	  { cat $(BINDINGS)/java/mvn.log; false; }
	rm -rf $(BINDINGS)/java/lib
	cp -r bindings/java/examples/target/lib $(BINDINGS)/java/lib
	cp bindings/java/examples/target/blacklion-examples.jar $(BINDINGS)/java/
	for n in oscillator listener ground null-node raw-rtt; do cp bindings/java/launcher.sh $(BINDINGS)/java/blacklion-java-$$n; done
	touch $@

test: setup cpp fsw yamcs bindings
	$(PY) -m ruff check src tests bench examples
	$(PY) -m ruff format --check src tests bench examples
	$(PY) -m mypy
	$(PY) -m pytest -q

# The paper's flat-sat (scenarios/flatsat.toml, docs/flatsat.md) at maximum pace, headless.
demo: setup cpp fsw
	rm -rf runs/demo
	$(VENV)/bin/blacklion run scenarios/flatsat.toml --out runs/demo --pace max
	$(VENV)/bin/blacklion inspect runs/demo
	@echo "results: runs/demo/report.md (figures attitude.png, messages.png, errors.png, wheels.png, timeline.png; checks in report.md and summary.json; recording.blr, summary.json, logs/)"

demo-oscillators: setup
	rm -rf runs/demo-oscillators
	$(VENV)/bin/blacklion run examples/oscillators/scenario.toml --out runs/demo-oscillators
	$(VENV)/bin/blacklion inspect runs/demo-oscillators
	$(PY) examples/oscillators/check.py runs/demo-oscillators
	@echo "results: runs/demo-oscillators (summary.json, recording.blr, logs/)"


bench: setup cpp fsw yamcs
	$(PY) -m pip install -q $(PIP_SYSTEM_ZMQ) -e '.[dev,bench]'
	$(PY) bench/null_nodes.py --record docs/benchmarks.md
	$(PY) bench/ring.py --record docs/benchmarks.md
	$(PY) bench/basilisk_node.py --record docs/benchmarks.md
	$(PY) bench/fsw_sbc.py --record docs/benchmarks.md
	$(PY) bench/faults.py --record docs/benchmarks.md
	$(PY) bench/ctl.py --record docs/benchmarks.md
	$(PY) bench/viz_listener.py --record docs/benchmarks.md
	$(PY) bench/yamcs_node.py --record docs/benchmarks.md
	$(PY) bench/flatsat.py --record docs/benchmarks.md

# ruff, then mypy on src/blacklion ([tool.mypy] in pyproject.toml; the *_pb2 stubs come from proto)
lint: setup
	$(PY) -m ruff check src tests bench examples
	$(PY) -m ruff format --check src tests bench examples
	$(PY) -m mypy

clean:
	rm -rf $(GENERATED) runs build *.egg-info src/*.egg-info ground/mdb/blacklion.xml bindings/java/*/target
