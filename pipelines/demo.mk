# The demo pipeline on the shipped sample data, one file target per stage, so that an
# interrupted pipeline resumes where it stopped. Called by the top-level Makefile as
#   make -f pipelines/demo.mk KS=.venv/bin/ks OUT=build/demo all
KS  ?= ks
OUT ?= build/demo
SAMPLE := sample_data

.PHONY: all
all: $(OUT)/demos.h5
	@echo "demo artifacts in $(OUT)/:"; ls -1 $(OUT)

$(OUT):
	mkdir -p $(OUT)

# --- ingest (issue: foundation) -----------------------------------------------------------
# Rebuilt when a sample log or the hand config changes.
DEMO_LOGS := $(wildcard $(SAMPLE)/demos/csv/*.csv $(SAMPLE)/demos/csv/*.json $(SAMPLE)/demos/bag/*/*)
$(OUT)/demos.h5: $(DEMO_LOGS) pipelines/hand.toml | $(OUT)
	$(KS) ingest $(SAMPLE)/demos/csv $(SAMPLE)/demos/bag --hand pipelines/hand.toml --rate 100 --out $@ --force
