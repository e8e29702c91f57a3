# mrta: the two commands a newcomer needs are `make run` and `make test`.
CARGO ?= cargo
MRTA_BENCH_MAPS ?= ../shared/maps
export MRTA_BENCH_MAPS

PY := training/.venv/bin/python
VENV_STAMP := training/.venv/.installed

# The debug binary the sidecar's tests and the contract test drive is the one `cargo test` builds
# for the integration tests (`cargo test --no-run`): `cargo build` would compile the workspace
# and a third of its dependencies again, with the features the dev-dependencies leave out.

.PHONY: run demo loadtest test test-rust test-python test-contract test-deploy bench maps eval eval-quick data train-cpu train-payload train-ablations train-baselines train-pure train-scarce train-scarce-fast export check-toolchain

# ONNX Runtime for the e2an policy when the sidecar's environment is absent: just the
# onnxruntime wheel from PyPI, for its shared library (ort loads it at run time).
ORT_VENV := .ort-venv
ORT_STAMP := $(ORT_VENV)/.installed

## run: build and start the service on 127.0.0.1:8080 with the bundled maps and models (Ctrl-C stops it)
run: check-toolchain $(ORT_STAMP)
	$(CARGO) build --release
	@echo "serving on http://127.0.0.1:8080, sessions kept in data/mrta.db -- try: curl -s localhost:8080/v1/maps (README: Service API)"
	./target/release/mrta serve --http 127.0.0.1:8080 --maps-dir maps --models-dir models

## demo: generate 20 instances on a bundled maze and evaluate every policy offline
demo: check-toolchain $(ORT_STAMP)
	$(CARGO) build --release
	./target/release/mrta scenario gen --preset basic --map maps/maze-100-c10.map --count 20 --seed 1 --out target/demo
	@for p in edf nearest bigmrta random e2an; do ./target/release/mrta eval --policy $$p target/demo > target/demo-summary-$$p.json; done

## loadtest: 50 live basic 7/100 sessions against a server started here (edf, then the sessions' default: the plan)
loadtest: check-toolchain $(ORT_STAMP)
	$(CARGO) build --release
	@./target/release/mrta serve --http 127.0.0.1:18080 & pid=$$!; sleep 2; \
	./target/release/mrta loadtest --http http://127.0.0.1:18080 --sessions 50 --rate 500 --duration 30 --policy edf; \
	./target/release/mrta loadtest --http http://127.0.0.1:18080 --sessions 50 --rate 500 --duration 30; \
	kill $$pid

## test: formatting, lints and the whole test suite, Rust, the Python sidecar and the API contract (what CI runs)
test:
	@# the sidecar's environment (torch: mostly download and unpacking) installs while Rust compiles
	$(MAKE) -j2 test-rust $(VENV_STAMP)
	$(MAKE) test-python test-contract test-deploy

# the Rust tests need only the ONNX Runtime library, not the sidecar's torch environment
test-rust: check-toolchain $(ORT_STAMP)
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	@rm -f target/tmp/skipped-tests.txt
	$(CARGO) test --workspace
	@if [ -s target/tmp/skipped-tests.txt ]; then \
		echo "skipped: $$(wc -l < target/tmp/skipped-tests.txt) test(s) skipped part of their work:"; \
		cat target/tmp/skipped-tests.txt; \
	else echo "skipped: none"; fi

test-python: $(VENV_STAMP)
	$(PY) -m ruff check training
	$(PY) -m ruff format --check training
	$(CARGO) test --workspace --no-run -q
	MRTA_BIN=target/debug/mrta $(PY) -m pytest -q training/tests
	rm -rf target/eval-ci
	MRTA_BIN=target/debug/mrta $(PY) -m mrta_train.suite --check --jobs 2 --out target/eval-ci

## test-contract: Schemathesis runs openapi.yaml against a live server with an API key (seeded, bounded)
test-contract:
	$(CARGO) test --workspace --no-run -q
	tests/contract/run.sh target/debug/mrta

## test-deploy: the Kubernetes manifests (kubernetes-validate --strict) and the compose file (the
##              compose specification's JSON schema) checked as a cluster and compose would read them
DEPLOY_VENV := .deploy-venv
test-deploy: $(DEPLOY_VENV)/.installed
	$(DEPLOY_VENV)/bin/kubernetes-validate --strict --quiet deploy/k8s/*.yaml
	$(DEPLOY_VENV)/bin/check-jsonschema --builtin-schema vendor.compose-spec deploy/docker-compose.yml

$(DEPLOY_VENV)/.installed:
	python3 -m venv $(DEPLOY_VENV)
	$(DEPLOY_VENV)/bin/pip install -q kubernetes-validate==1.37.0 check-jsonschema==0.40.0
	touch $@

$(ORT_STAMP):
	@test -f $(VENV_STAMP) || { python3 -m venv $(ORT_VENV) && $(ORT_VENV)/bin/pip install -q onnxruntime==1.31.1; }
	@mkdir -p $(ORT_VENV) && touch $@

# The sidecar's virtual environment (torch from PyPI: a few GB, a minute or two to install).
$(VENV_STAMP): training/pyproject.toml
	python3 -m venv training/.venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e 'training[test]'
	touch $@

## bench: criterion benchmarks (figures go into docs/BENCHMARKS.md)
bench: check-toolchain
	$(CARGO) bench --bench distances

## maps: regenerate the bundled maps in maps/
maps: check-toolchain
	$(CARGO) build --release
	maps/generate.sh

## eval: the paper's experiments into docs/RESULTS.md and docs/figures/ (hours; cached in results/, committed, resumable;
##       EVAL_ARGS="--only 1,6 --skip-slow" runs a part)
eval: check-toolchain $(VENV_STAMP)
	$(CARGO) build --release
	$(PY) -m mrta_train.suite $(EVAL_ARGS)

## eval-quick: the same suite on 3 instances per cell with short solver budgets (minutes; target/eval-quick)
eval-quick: check-toolchain $(VENV_STAMP)
	$(CARGO) build --release
	$(PY) -m mrta_train.suite --quick

## data: the distance table and validation sets the training recipes read (needs the benchmark maps)
data: check-toolchain
	$(CARGO) build --release
	./target/release/mrta maps distances $(MRTA_BENCH_MAPS)/maze-128-128-10.map --fit 100x100 --out data/maze-128-128-10@100
	./target/release/mrta scenario gen --preset basic --map data/maze-128-128-10@100/map.map --robots 7 --tasks 100 --count 128 --seed 7001 --out data/val/basic7-maze10 --with-distances
	./target/release/mrta scenario gen --preset basic --map $(MRTA_BENCH_MAPS)/maze-128-128-2.map --fit 100x100 --robots 5 --tasks 100 --count 128 --seed 7002 --out data/val/hard5-maze2 --with-distances
	./target/release/mrta maps distances $(MRTA_BENCH_MAPS)/den520d.map --fit 100x100 --out data/den520d@100
	./target/release/mrta scenario gen --preset payload --map data/den520d@100/map.map --robots 15 --tasks 100 --count 128 --seed 7003 --out data/val/payload15-den520d --with-distances
	./target/release/mrta scenario gen --preset payload --map data/den520d@100/map.map --robots 8 --tasks 100 --count 128 --seed 7004 --out data/val/payload8-den520d --with-distances
	for m in maze-32-32-4 room-64-64-16 random-64-64-20; do ./target/release/mrta maps distances $(MRTA_BENCH_MAPS)/$$m.map --fit 100x100 --out data/$$m@100; done
	./target/release/mrta scenario gen --preset basic --map data/room-64-64-16@100/map.map --robots 3 --tasks 100 --count 128 --seed 7011 --out data/val/hard3-room16 --with-distances
	./target/release/mrta scenario gen --preset basic --map data/maze-128-128-10@100/map.map --robots 4 --tasks 100 --count 128 --seed 7012 --out data/val/hard4-maze10 --with-distances
	./target/release/mrta scenario gen --preset basic --map data/maze-128-128-10@100/map.map --robots 4 --tasks 150 --count 128 --seed 7013 --out data/val/hard4-150-maze10 --with-distances
	./target/release/mrta scenario gen --preset basic --map data/maze-128-128-10@100/map.map --robots 7 --tasks 100 --count 128 --seed 7014 --allowed-share 0.3 --allowed-max 3 --priorities 1,2,5 --out data/val/constrained7-maze10 --with-distances

## train-cpu: the CPU recipe (at most 58 minutes on 2 cores; resumes from training/runs/cpu-basic/last.pt)
train-cpu: $(VENV_STAMP)
	@test -f data/maze-128-128-10@100/distances.npy || $(MAKE) data
	$(PY) -m mrta_train.train --config training/configs/cpu-basic.json

## train-payload: the payload model on den520d (about 60 minutes, one thread)
train-payload: $(VENV_STAMP)
	@test -f data/den520d@100/distances.npy || $(MAKE) data
	$(PY) -m mrta_train.train --config training/configs/cpu-payload.json

## train-ablations: FFE and FFD, the basic and payload recipes with the encoder or the decoder swapped
## (at most 30 minutes each on basic, 58 on payload: the budgets of e2an-basic and e2an-payload)
train-ablations: $(VENV_STAMP)
	@test -f data/maze-128-128-10@100/distances.npy || $(MAKE) data
	$(PY) -m mrta_train.train --config training/configs/cpu-basic-ffe.json
	$(PY) -m mrta_train.train --config training/configs/cpu-basic-ffd.json
	$(PY) -m mrta_train.train --config training/configs/cpu-payload-ffe.json
	$(PY) -m mrta_train.train --config training/configs/cpu-payload-ffd.json

## train-baselines: the learned baselines CapAM and CAM (Euclidean encoders, E2AN's decoder, same training)
train-baselines: $(VENV_STAMP)
	@test -f data/maze-128-128-10@100/distances.npy || $(MAKE) data
	$(PY) -m mrta_train.train --config training/configs/cpu-basic-capam.json
	$(PY) -m mrta_train.train --config training/configs/cpu-basic-cam.json

## train-pure: the paper-pure model, REINFORCE from scratch (no imitation warm start; 40 minutes)
train-pure: $(VENV_STAMP)
	@test -f data/maze-128-128-10@100/distances.npy || $(MAKE) data
	$(PY) -m mrta_train.train --config training/configs/cpu-basic-pure.json

## train-scarce: E2AN taught by the plan policy's schedules on scarce fleets and four maps (mrta-dagger:
## five rounds of its episodes, then three of the model's own, labelled by it; about 70 minutes on
## 2 cores; resumes from training/runs/cpu-scarce, its labelled shards kept there)
train-scarce: $(VENV_STAMP)
	@test -f data/val/constrained7-maze10/instance-0000.json || $(MAKE) data
	$(PY) -m mrta_train.dagger --config training/configs/cpu-scarce.json

## train-scarce-fast: a smaller, faster student of e2an-scarce, taught its choices in the teacher
## run's first two rounds of states (their shards reused), then in its own episodes' states
train-scarce-fast: $(VENV_STAMP)
	@test -f training/runs/cpu-scarce/last.pt || $(MAKE) train-scarce
	mkdir -p training/runs/cpu-scarce-fast/shards
	cp -n training/runs/cpu-scarce/shards/round0[01]-*.pt training/runs/cpu-scarce-fast/shards/
	$(PY) -m mrta_train.dagger --config training/configs/cpu-scarce-fast.json

## export: trained checkpoints to models/ with cards and weights; golden vectors for e2an-basic
## (golden instances live on the project's own maps: third-party maps are never committed)
export: $(VENV_STAMP)
	$(CARGO) build --release
	./target/release/mrta scenario gen --preset basic --map maps/maze-100-c10.map --robots 7 --count 1 --seed 11 --out data/golden/basic7-maze --with-distances
	./target/release/mrta scenario gen --preset basic --map maps/rooms-100-r8.map --robots 5 --count 1 --seed 12 --out data/golden/hard5-rooms --with-distances
	$(PY) -m mrta_train.export training/runs/cpu-basic/best.pt --out models/e2an-basic.onnx \
		--golden data/golden/basic7-maze/instance-0000.json data/golden/hard5-rooms/instance-0000.json
# run:model[:checkpoint], best.pt unless named: e2an-scarce is its run's last round (its
# rounds validate within 0.6 points of each other; the last has learned from every shard)
	@for pair in cpu-basic-ffe:ffe-basic cpu-basic-ffd:ffd-basic cpu-basic-pure:e2an-basic-pure cpu-payload:e2an-payload cpu-payload-ffe:ffe-payload cpu-payload-ffd:ffd-payload cpu-basic-capam:capam-basic cpu-basic-cam:cam-basic cpu-scarce:e2an-scarce:last cpu-scarce-fast:e2an-scarce-fast; do \
		run=$${pair%%:*}; rest=$${pair#*:}; name=$${rest%%:*}; ck=best; \
		case $$rest in *:*) ck=$${rest#*:};; esac; ck=training/runs/$$run/$$ck.pt; \
		if [ -f $$ck ]; then $(PY) -m mrta_train.export $$ck --out models/$$name.onnx; fi; \
	done

# rustfmt and clippy ship as rustup components; add them where a toolchain lacks them.
check-toolchain:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust from https://rustup.rs"; exit 1; }
	@$(CARGO) fmt --version >/dev/null 2>&1 || rustup component add rustfmt
	@$(CARGO) clippy --version >/dev/null 2>&1 || rustup component add clippy
