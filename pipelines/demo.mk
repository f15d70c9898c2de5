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
$(OUT)/demos.h5: | $(OUT)
	$(KS) ingest $(SAMPLE)/demos/csv $(SAMPLE)/demos/bag --out $@ --force
