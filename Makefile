# The two commands: `make run` and `make test`. Both start with `make setup`, which is idempotent.
PYTHON ?= python3
POSTGRES_ADMIN ?= postgresql+psycopg://postgres@127.0.0.1:5432/test
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-done

.PHONY: setup run docs docs-serve screenshots experiment benchmark benchmark-hemisphere benchmark-hemisphere-32 benchmark-prior-kinds prior test check lint typecheck unit bench soak fuzz repeat clean postgres frontend-check e2e browser api

FRONT := frontend
FRONT_STAMP := $(FRONT)/node_modules/.install-done
FRONT_BUILD := $(FRONT)/dist/index.html
FRONT_SOURCES := $(shell find $(FRONT)/src $(FRONT)/public $(FRONT)/scripts -type f 2>/dev/null) $(FRONT)/package.json $(FRONT)/index.html $(FRONT)/vite.config.ts $(FRONT)/tsconfig.json

setup: $(STAMP) $(FRONT_BUILD)

# the dashboard: npm packages from package-lock.json, then the Vite build the server serves at /
$(FRONT_STAMP): $(FRONT)/package.json $(FRONT)/package-lock.json
	cd $(FRONT) && npm ci --no-audit --no-fund --loglevel=error
	touch $(FRONT_STAMP)

$(FRONT_BUILD): $(FRONT_STAMP) $(FRONT_SOURCES)
	cd $(FRONT) && npm run build --silent

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

# `run`: migrate the embedded SQLite archive, make a local admin key on first start, serve on the simulated rig.
# Another address: `make run PORT=8080` (HOST=0.0.0.0 to serve the lab's network: reading then needs a key).
ADMIN_KEY := .btfscan/admin-key
HOST ?= 127.0.0.1
PORT ?= 8000
run: setup
	$(BIN)/btfscan db upgrade
	$(BIN)/btfscan keys ensure --role admin --file $(ADMIN_KEY)
	$(BIN)/btfscan serve --host $(HOST) --port $(PORT)

# the documentation site into out/site (open out/site/index.html); `make test` builds it strictly in tests/test_docs.py
export NO_MKDOCS_2_WARNING := 1
docs: setup
	$(BIN)/mkdocs build --strict --site-dir out/site

docs-serve: setup
	$(BIN)/mkdocs serve

# the docs' screenshots, as the browser tests take them (frontend/test-results/docs): commit docs/img/screens after
screenshots: e2e
	cp frontend/test-results/docs/*.png docs/img/screens/

# the paper's experiment on the four simulated materials (about 5 minutes); its summary is kept for the docs
experiment: setup
	$(BIN)/btfscan experiment --out out/experiment
	cp out/experiment/summary.md bench/results/experiment.md

# the strategies against the greedy oracle on the random family's report seeds (about 4 minutes)
benchmark: setup
	$(BIN)/btfscan benchmark-strategies --n 10:60 --out out/benchmark
	cp out/benchmark/table.md bench/results/strategies.md
	$(BIN)/btfscan benchmark-strategies --n 10:60 --materials green-resin,stainless-sus2b,beige-fleece,black-velvet --out out/benchmark-named
	cp out/benchmark-named/table.md bench/results/strategies-named.md

# the strategies x reconstructors on hemisphere scans of the report seeds, scored on the sphere (64 px, 200 seeds:
# about 3.5 hours on 2 cores; bench/results/strategies-ubo81-32px.md is the 32 px run on 40 of them, 40 minutes).
# Each material's scores are kept in bench/results/strategies-ubo81.jsonl as made: stopped, it goes on from there
# (commit the file; a change to evaluation/ or a room below it makes every material again)
benchmark-hemisphere: setup
	$(BIN)/btfscan benchmark-strategies --plan ubo81 --n 66,131,328,656 --out out/benchmark-ubo81 --kept bench/results/strategies-ubo81.jsonl
	cp out/benchmark-ubo81/table.md bench/results/strategies-ubo81.md

benchmark-hemisphere-32: setup
	$(BIN)/btfscan benchmark-strategies --plan ubo81 --seeds 1000:1039 --size 32 --n 66,131,328,656 --out out/benchmark-ubo81-32
	cp out/benchmark-ubo81-32/table.md bench/results/strategies-ubo81-32px.md

# the learned prior without each kind of the family, tested on that kind (about 10 minutes)
benchmark-prior-kinds: setup
	$(BIN)/python bench/prior_kinds.py

# the learned prior of `btfscan reconstruct` from the random family's design seeds 0-199 (about 6 minutes on 2 cores);
# commit the .npz and its provenance .json after
prior: setup
	$(BIN)/btfscan train-prior

lint: setup
	$(BIN)/ruff check backend tests bench migrations docs
	$(BIN)/ruff format --check backend tests bench migrations docs

typecheck: setup
	$(BIN)/mypy

# the storage tests need PostgreSQL at 127.0.0.1:5432 (BTFSCAN_TEST_POSTGRES overrides); start the local one if down
postgres:
	@pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null || pg_ctlcluster --skip-systemctl-redirect $$(ls /etc/postgresql) main start

unit: setup postgres
	$(BIN)/pytest

# svelte-check, the client's types against the server's schema, and the unit tests of the dashboard
frontend-check: setup
	cd $(FRONT) && npm run --silent check && npm run --silent api:check && npm test --silent

# Debian's Chromium for the browser tests (CI runs as root on a clean machine)
browser:
	@test -x /usr/bin/chromium || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)

e2e: setup browser
	cd $(FRONT) && npm run --silent e2e

# regenerate the dashboard's API client after the API changed
api: setup
	$(BIN)/btfscan openapi --out $(FRONT)/src/lib/openapi.json
	cd $(FRONT) && npm run --silent api

check: lint typecheck unit frontend-check

test: check e2e

# every benchmark; each writes what it prints to bench/results/NAME.txt (the docs show those files: commit them)
bench: setup postgres
	$(BIN)/python bench/run.py
	$(BIN)/python bench/hemisphere.py
	$(BIN)/python bench/reconstruction.py
	$(BIN)/python bench/camera.py --json bench/results/camera.json
	$(BIN)/python bench/server.py
	$(BIN)/python bench/durations.py
	$(BIN)/python bench/soak.py
	$(BIN)/python bench/soak.py --postgres $(POSTGRES_ADMIN)

# 20 scans on two fault-injecting rigs, workers killed twice (a few minutes); writes bench/results/soak.json
soak: setup
	$(BIN)/python bench/soak.py

# schemathesis over every operation with 200 cases each, and 200 hostile dataset zips of each kind (`make test`
# runs 10 of each)
fuzz: setup
	BTFSCAN_FUZZ_EXAMPLES=200 $(BIN)/pytest tests/api/test_fuzz.py tests/api/test_fuzz_imports.py -q

# the whole Python suite N times in a row (default 5), stopping at the first failure: a flaky test shows here
N ?= 5
repeat: setup postgres
	for i in $$(seq $(N)); do echo "run $$i of $(N)"; $(BIN)/pytest -q || exit 1; done

clean:
	rm -rf $(VENV) out .mypy_cache .ruff_cache .pytest_cache .hypothesis $(FRONT)/node_modules $(FRONT)/dist
