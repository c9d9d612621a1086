# SPADE: one command each for the demo and the test suite on a fresh machine.
SHELL := /bin/bash
DEPS := $(or $(SPADE_DEPS),$(HOME)/.cache/spade)
# A stable absolute libtorch path (cargo's [env] fallback is relative to the checkout), so a
# shared target folder is not rebuilt for every clone.
export LIBTORCH := $(DEPS)/libtorch
CARGO ?= cargo
JOBS ?= 2

PHONY_EXTRA := realworld resolution
.PHONY: $(PHONY_EXTRA) aligned demo test lint bootstrap-infer bootstrap-full build bench bench-peers report report-heldout dataset dataset-2 fixture train models

bootstrap-infer:
	scripts/bootstrap.sh infer

bootstrap-full:
	scripts/bootstrap.sh full

## make demo: install ffmpeg + ONNX Runtime, build spade-infer (release), run it on the demo clip.
demo: bootstrap-infer
	$(CARGO) build --release -j $(JOBS) -p spade-infer -p spade-report
	scripts/demo.sh

## make test: install everything the tests need, run the whole suite.
test: bootstrap-full
	$(CARGO) test --workspace --all-targets -j $(JOBS)

lint: bootstrap-full
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -j $(JOBS) -- -D warnings

## make bench: plain cargo bench (default members: every crate): metrics at 256 and 512; per-frame
## inference (identity, yang2010, frame, temporal windows 4/8/16) at 128/256/512; video decode/encode;
## one training step per arch; the root's end-to-end benches (benches/e2e.rs).
bench: bootstrap-full
	$(CARGO) bench -j $(JOBS)

## make bench-peers: the same work by scikit-image, Python onnxruntime (session and an imageio-ffmpeg
## pipeline) and PyTorch, in one run, as ratios; the sgemm peak; writes docs/performance_tables.md.
bench-peers: bootstrap-full
	JOBS=$(JOBS) bash scripts/bench_peers.sh

## make report: evaluate every method on the test split of $(DATASET) (cached in $(RESULTS)) and
## regenerate docs/results_tables.md, docs/results.csv and docs/plots/; then the shipped models on
## SPADE-2's test and held-out splits where rendered (data/spade-2g, else data/spade-2; cached in
## results-spade2) -> docs/results_spade2.md.
RESULTS ?= results
report: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-report -p spade-infer
	DATASET=$(DATASET) RESULTS=$(RESULTS) RUNS=$(RUNS) scripts/results.sh

## make report-heldout: 100 more unseen objects (another seed) for tighter intervals; docs/results_heldout.md.
report-heldout: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-report -p spade-infer -p spade-datagen
	scripts/heldout.sh

## make dataset: render SPADE-mini (DATASET=data/spade-mini): 250 objects x 32 frames, 128x128, 16 spp, with flow.
## Measured 0.25 s per frame pair here (idle 2 cores), about 35 minutes; resumable (rerun to continue).
DATASET ?= data/spade-mini
dataset: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-datagen
	mkdir -p $(dir $(DATASET))
	$(or $(CARGO_TARGET_DIR),target)/release/spade-datagen render --out $(DATASET) --sequences 250 --frames 32 --res 128 --samples 16 --seed 0 --flow
	$(or $(CARGO_TARGET_DIR),target)/release/spade-datagen check $(DATASET)

## make dataset-2: render SPADE-2 in the background (scripts/dataset2.sh; log in $(DATASET2).log):
## 120 sequences x 20 frames at 256x256 with flow and camera artefacts (measured here: about 2 s
## per frame pair on 2 idle cores, about 80 minutes), then 4 sequences at 1024x1024 and the same 4
## at 512x512 and 256x256 for the real-resolution check (about 60 minutes more). Resumable (run it again) and shardable (SHARD=I/N).
DATASET2 ?= data/spade-2
SEQUENCES2 ?= 120
FRAMES2 ?= 20
dataset-2: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-datagen
	mkdir -p $(dir $(DATASET2))
	DATASET2=$(DATASET2) SEQUENCES2=$(SEQUENCES2) FRAMES2=$(FRAMES2) SHARD=$(SHARD) nohup bash scripts/dataset2.sh > $(DATASET2).log 2>&1 &
	@echo "rendering SPADE-2 in the background: tail -f $(DATASET2).log; then spade-datagen check $(DATASET2)"

## make aligned: the aligned temporal model (docs/aligned.md): the shipped frame model's outputs
## cached, the fusion stage on the motion model's flow, on the exact flow (the oracle) and without
## the LSTM (scripts/aligned.sh, resumable), then the ablation tables (scripts/aligned_eval.sh).
## Needs data/spade-2 (data/spade-mini mixed in when present). The shipped stage
## (models/aligned.onnx, --temporal) came from `spade-train fuse` runs recorded in docs/aligned.md.
aligned: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-train -p spade-infer -p spade-report
	scripts/aligned.sh
	scripts/aligned_eval.sh

## make fixture: re-render the committed tiny fixture (4 sequences, 8 frames, 64x64, 16 samples, flow).
fixture: bootstrap-full
	$(CARGO) build -j $(JOBS) -p spade-datagen
	rm -rf fixtures/tiny
	$(or $(CARGO_TARGET_DIR),target)/debug/spade-datagen render --out fixtures/tiny --sequences 4 --frames 8 --res 64 --samples 16 --seed 1 --flow -q

## make train: scripts/train.sh in the background (stage 1 and 2: the frame model; stage 3: frame,
## temporal, temporal-nolstm warm-started from it with one budget); logs in $(RUNS)/stage1.log,
## $(RUNS)/stage2.log, $(RUNS)/stage3/ARCH.log; resumable; about 35 minutes on a 2-core Xeon with AMX (width 48, bf16 where the CPU has AMX, else f32; BF16=0/1 chooses). Then `make models` exports stage 3.
RUNS ?= runs
STEPS ?= 300
STAGE1_EPOCHS ?= 12
STAGE2_EPOCHS ?= 4
STAGE3_EPOCHS ?= 3
train: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-train
	mkdir -p $(RUNS)
	DATASET=$(DATASET) RUNS=$(RUNS) STEPS=$(STEPS) STAGE1_EPOCHS=$(STAGE1_EPOCHS) STAGE2_EPOCHS=$(STAGE2_EPOCHS) STAGE3_EPOCHS=$(STAGE3_EPOCHS) \
	  nohup bash scripts/train.sh > $(RUNS)/train.log 2>&1 &
	@echo "training in the background: tail -f $(RUNS)/train.log $(RUNS)/stage*.log $(RUNS)/stage3/*.log"

## make models: export the best checkpoints to models/ with their model cards (embedded on the next build).
models:
	$(CARGO) build --release -j $(JOBS) -p spade-train
	for a in frame temporal; do \
	  $(or $(CARGO_TARGET_DIR),target)/release/spade-train export $(RUNS)/stage3/$$a --out models/$$a.onnx && \
	  $(or $(CARGO_TARGET_DIR),target)/release/spade-train card $(RUNS)/stage3/$$a > models/$$a.md; \
	done
	$(or $(CARGO_TARGET_DIR),target)/release/spade-train export $(RUNS)/stage3/temporal-nolstm --out $(RUNS)/temporal-nolstm.onnx

## make realworld: real clips (OpenCV's cup and box videos from Debian's opencv-doc, scikit-image's
## espresso photograph panned; installed and sha256-checked by the script) at 480p-4K through every
## method (spade-report realworld) -> docs/realworld_tables.md, then docs/realworld_contact.jpg.
realworld: bootstrap-infer
	$(CARGO) build --release -j $(JOBS) -p spade-infer -p spade-report
	scripts/realworld.sh
	scripts/contact_sheet_realworld.sh

## make resolution: working resolution on SPADE-2's 1024/512/256 renders of the same scenes
## (needs make dataset-2's large sets and runs2/frame.onnx from make aligned) -> docs/resolution.md.
resolution: bootstrap-full
	$(CARGO) build --release -j $(JOBS) -p spade-report
	scripts/resolution_check.sh
