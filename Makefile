# facerender build glue. `make render` and `make test` set up the virtualenv on
# first use (packages from requirements.txt, including a libLLVM that drjit can
# use); later runs find the stamp file and go straight to work.

PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.facerender-installed

.PHONY: render test bench golden emotions turntable shots groom morph setup clean-venv

setup: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "facerender needs $(PYTHON) on PATH" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e .
	$(BIN)/python -m pipeline.llvm_check
	@touch $(STAMP)

render: $(STAMP)
	$(BIN)/facerender render scenes/default.usda -o renders/default

# The suite runs in TEST_JOBS worker processes (pytest-xdist): the cores, at most 4 (each
# worker holds its own scenes, a few GB at most). A test module stays on one worker, so its
# module fixtures (scenes, renders) are built once. `make test TEST_JOBS=1` runs in one process.
TEST_JOBS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)

test: test-jobs $(STAMP)
	$(BIN)/python -m pytest $(if $(filter 1,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadscope)

# (before the virtualenv's set-up: a bad value fails at once, naming the variable)
.PHONY: test-jobs
test-jobs:
	@case '$(TEST_JOBS)' in ''|*[!0-9]*|0|0*) \
	  echo "make test: TEST_JOBS='$(TEST_JOBS)': expected a whole number of worker processes >= 1" >&2; exit 2;; esac

bench: $(STAMP)
	$(BIN)/facerender bench rig

# Where a frame's time goes (rig, maps, scene update, render, write) per quality preset,
# and the kernels compiled after the first frame (must be 0), then a frame with 8 motion-blur
# sub-frames beside the closed shutter at equal spp; a few minutes here.
.PHONY: bench-render
bench-render: $(STAMP)
	$(BIN)/facerender bench render

# Regenerate the golden references after an intended change to the look, the
# rig or the renderer (then commit tests/data/golden).
golden: $(STAMP)
	$(BIN)/python tests/golden.py --bless

emotions: $(STAMP)
	$(BIN)/facerender render scenes/emotions.usda -o renders/emotions

# One turn around the character holding a smile: frames, contact sheet and MP4.
turntable: $(STAMP)
	$(BIN)/facerender turntable scenes/assets/ict_face/ict_face_groomed.usda --expression joy -o renders/turntable

# Regrow the characters' procedural grooms (brows, lashes, vellus) after re-importing or re-fitting them.
groom: $(STAMP)
	$(BIN)/python -m rig.ict.groom scenes/assets/ict_face/ict_face.usdc -o scenes/assets/ict_face/groom.usdc
	$(BIN)/python -m rig.ict.groom scenes/assets/lee_perry_smith/lee_perry_smith.usdc -o scenes/assets/lee_perry_smith/groom.usdc

# The ICT head with a characterMorph DOF into the scanned character (rig/character_morph.py):
# rewrite it after re-importing or re-fitting either character.
morph: $(STAMP)
	$(BIN)/python -m rig.character_morph scenes/assets/ict_face/ict_face.usdc scenes/assets/lee_perry_smith/lee_perry_smith.usdc -o scenes/assets/morph/ict_to_lps.usdc

# Re-author the shots after re-importing the character.
shots: $(STAMP)
	$(BIN)/python scenes/make_default_shot.py
	$(BIN)/python scenes/make_emotions_shot.py
	$(BIN)/python scenes/make_morph_shot.py

clean-venv:
	rm -rf $(VENV)
