# KeyPose Motion Graph: environments, extension build, tests.
#
#   make env                      venvs in .venvs/ (+ Debian packages when root)
#   make build                    extension zips, one per platform, in dist/
#   make test                     env + build + every tier, one summary line each
#   make test-core [T=...]        bpy-free core tests (.venvs/core: NumPy 2.2, Python 3.11)
#   make test-core-new [T=...]    the same on the newest NumPy / SciPy / scikit-learn (Python 3.13)
#   make test-blender V=4.5 [T=tests/blender/test_x.py] [ARGS="-k name -x"]
#                                 V = 4.2 | 4.5 | 5.0 (Python 3.11) | 5.2 | 5.3 (Python 3.13)
#                                     (bpy venvs, add-on from the zip)
#                                     3.4 (Debian's blender, legacy add-on)
#   make test-gui-panel           panel + picker clicks + generate in a real window (Xvfb)
#   make test-gui [GUI_EXPECT_TAB=1]    real window under Xvfb, screenshot check;
#                                 with 1 the "KeyPose" sidebar tab must be registered and shown
#   make demo ARGS="..."          headless demo (keypose_addon/cli.py)
#   make bench ARGS="..."         benchmarks (tools/bench.py)
#   make fuzz ARGS="--seed N"     fuzz the CLI and core (tools/fuzz.py, out/fuzz.json)
#   make docs                     refresh docs/screenshot_*.png from the real-window GUI test
#   make clean                    build/, dist/, out/ (keeps .venvs; `make distclean` drops them)

SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
.DEFAULT_GOAL := test

VENVS := .venvs
BPY_VERSIONS := 4.2 4.5 5.0 5.2 5.3
LOGS := out/logs
SUMMARY := $(LOGS)/summary.txt
V ?= 4.5
T ?=
ARGS ?=
# 1 (the add-on registers its sidebar panels): the GUI tier also
# requires the "KeyPose" tab (tests/gui/smoke.py --expect-tab).
GUI_EXPECT_TAB ?= 1

.PHONY: env build test test-core test-core-new test-blender test-gui test-gui-panel demo bench fuzz docs clean distclean

env:
	@tools/setup_env.sh

build: env
	@$(VENVS)/bpy-4.5/bin/python tools/build_extension.py --bpy-python $(VENVS)/bpy-4.5/bin/python

# run_tier NAME, COMMAND: runs COMMAND with its output teed to out/logs/NAME.log,
# appends "NAME: status in Ns (pytest's last line)" to the summary.
# pytest exit 5 (no tests collected) and 77 (tier skipped: tools missing) pass.
define run_tier
	@mkdir -p $(LOGS); start=$$(date +%s); \
	( $(2) ) 2>&1 | tee $(LOGS)/$(1).log; rc=$${PIPESTATUS[0]}; \
	secs=$$(( $$(date +%s) - start )); \
	last="$$(grep -E ' in [0-9.]+s( \([0-9:]+\))?( =+)?$$|no tests ran|^gui_smoke: (ok|FAILED|SKIP)|^run_gui_test: ([0-9]+ passed|FAIL|SKIP)|^SKIP' $(LOGS)/$(1).log | tail -1 | sed -E 's/^=+ | =+$$//g')"; \
	case $$rc in \
	  0) status=passed;; \
	  5) status="passed, but RAN NO TESTS"; rc=0;; \
	  77) status=SKIPPED; rc=0;; \
	  *) status="FAILED (exit $$rc)";; \
	esac; \
	line="$$(printf '%-16s %-26s %4ss  %s' "$(1)" "$$status" "$$secs" "$$last")"; \
	echo "$$line" >> $(SUMMARY); echo "== $$line"; exit $$rc
endef

test: env build
	@mkdir -p $(LOGS); rm -f $(SUMMARY); fail=0; \
	$(MAKE) --no-print-directory test-core T= ARGS= || fail=1; \
	$(MAKE) --no-print-directory test-core-new T= ARGS= || fail=1; \
	for v in $(BPY_VERSIONS) 3.4; do \
	  $(MAKE) --no-print-directory test-blender V=$$v T= ARGS= NOBUILD=1 || fail=1; \
	done; \
	$(MAKE) --no-print-directory test-gui ARGS= || fail=1; \
	$(MAKE) --no-print-directory test-gui-panel ARGS= || fail=1; \
	echo; echo "== test summary (logs in $(LOGS)/)"; cat $(SUMMARY); \
	awk '{ s = $$0; while (match(s, /[0-9]+ (passed|failed|skipped|errors?)/)) { split(substr(s, RSTART, RLENGTH), a, " "); c[a[2]] += a[1]; s = substr(s, RSTART + RLENGTH) } } \
	  /gui_smoke: ok/ { c["passed"]++ } /gui_smoke: FAILED/ { c["failed"]++ } \
	  END { printf "total: %d passed, %d failed, %d skipped\n", c["passed"], c["failed"] + c["error"] + c["errors"], c["skipped"] }' $(SUMMARY); \
	exit $$fail

test-core: env
	$(call run_tier,core,$(VENVS)/core/bin/python -m pytest $(or $(T),tests/core) $(ARGS))

test-core-new: env
	$(call run_tier,core-new,$(VENVS)/core-new/bin/python -m pytest $(or $(T),tests/core) $(ARGS))

ifeq ($(V),3.4)
test-blender:
	$(call run_tier,blender-3.4,if ! command -v blender >/dev/null; then echo "SKIP: Debian blender not installed (apt-get install blender python3-pytest)"; exit 77; fi; \
	  blender --background --factory-startup --python tools/blender_pytest.py -- $(or $(T),tests/blender) $(ARGS))
else
test-blender: $(if $(NOBUILD),,build)
	@[[ -x $(VENVS)/bpy-$(V)/bin/python ]] || { echo "unknown V=$(V): use one of $(BPY_VERSIONS) 3.4"; exit 2; }
	$(call run_tier,blender-$(V),$(VENVS)/bpy-$(V)/bin/python -m pytest $(or $(T),tests/blender) $(ARGS))
endif

test-gui:
	$(call run_tier,gui,KEYPOSE_GUI_EXPECT_TAB=$(GUI_EXPECT_TAB) tools/gui_smoke.sh $(ARGS))

# the panel, the map picker (xdotool clicks) and generate in a real window
test-gui-panel:
	$(call run_tier,gui-panel,bash tests/gui/run_gui_test.sh $(ARGS))

demo: env
	@if [[ -f keypose_addon/cli.py ]]; then \
	  $(VENVS)/bpy-4.5/bin/python -m keypose_addon.cli demo $(ARGS); \
	else echo "demo not available yet: keypose_addon/cli.py missing"; exit 1; fi

bench: env
	@if [[ -f tools/bench.py ]]; then \
	  $(VENVS)/bpy-4.5/bin/python tools/bench.py $(ARGS); \
	else echo "bench not available yet: tools/bench.py missing"; exit 1; fi

docs:
	@bash tools/make_screenshots.sh $(ARGS)

# full fuzz run of the CLI and the core entry points (seed and findings in out/fuzz.json)
fuzz: env
	$(VENVS)/bpy-4.5/bin/python tools/fuzz.py $(ARGS)

clean:
	rm -rf build dist out .pytest_cache

distclean: clean
	rm -rf $(VENVS)
