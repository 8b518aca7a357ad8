# lunarshape — everything a fresh machine needs is installed from here.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
SITES   := IP-1 IP-2 IP-5 IP-7 IP-8.1 IP-9.2
OUT     ?= out
SEED    ?= 1

.PHONY: test-parallel system-packages install-cholmod test-cholmod wheel-check docs lint adjust-sites bench-strip test-slow test-full measure-sites bench-scans bench-bundle fuzz film-site demo test sites regression regression-accept bench accuracy install clean $(SITES)

# Python packages only, from wheels: no root, no compiler (the optional CHOLMOD is make install-cholmod)
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

## make system-packages: what no wheel brings, for the tests alone — headless Chromium, which opens the
## reports' pages (tests/browser.py). Installed when run as root (CI); otherwise named, and those
## tests skip saying so. make demo needs nothing of it.
system-packages:
	@if command -v chromium >/dev/null || command -v chromium-browser >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium; \
	else echo "lunarshape: the report's browser tests need Chromium, which is not installed: sudo apt-get install chromium (they are skipped without it)"; fi

## make install-cholmod: the optional extra lunarshape[cholmod] (scikit-sparse: CHOLMOD's supernodal
## Cholesky for the bundle's large sparse systems), compiled against SuiteSparse; the headers from
## apt when run as root, otherwise named
install-cholmod: $(STAMP)
	@test -f /usr/include/suitesparse/cholmod.h || if [ "$$(id -u)" = 0 ]; then \
		apt-get update -q && apt-get install -y -q libsuitesparse-dev libopenblas0-pthread; \
	else echo "lunarshape: CHOLMOD needs SuiteSparse's headers: sudo apt-get install libsuitesparse-dev libopenblas0-pthread"; exit 2; fi
	$(BIN)/pip install --quiet -e '.[test,cholmod]'

## make wheel-check: the sdist and the wheel (python -m build, no warning of ours), the wheel installed
## into a fresh venv outside the checkout and with pipx, and `lunarshape --version` and
## `lunarshape run IP-5` run from them, in another directory (CI)
WHEEL_DIR ?= $(OUT)/wheel
wheel-check: $(STAMP)
	$(BIN)/pip install --quiet build==1.6.1 pipx==1.21.8
	rm -rf $(WHEEL_DIR) && mkdir -p $(WHEEL_DIR)
	$(BIN)/python -m build --outdir $(WHEEL_DIR) . > $(WHEEL_DIR)/build.log 2>&1 || (cat $(WHEEL_DIR)/build.log; exit 1)
	@# setuptools' own "byte-compiling is disabled" follows PYTHONDONTWRITEBYTECODE; any other warning is ours
	@! grep -i "warning" $(WHEEL_DIR)/build.log | grep -v "byte-compiling is disabled"
	@ls -l $(WHEEL_DIR)/*.whl $(WHEEL_DIR)/*.tar.gz
	set -e; W=$$(realpath $(WHEEL_DIR)/*.whl); T=$$(mktemp -d); trap 'rm -rf $$T' EXIT; cd $$T; \
		$(PY) -m venv venv; venv/bin/pip install --quiet "$$W"; \
		venv/bin/lunarshape --version; venv/bin/lunarshape -q run IP-5 --out IP-5; test -s IP-5/summary.json; \
		PIPX_HOME=$$T/pipx PIPX_BIN_DIR=$$T/bin $(CURDIR)/$(BIN)/pipx install --quiet "$$W"; bin/lunarshape --version; \
		echo "wheel-check: installed, ran lunarshape run IP-5 from $$W"

## make test-cholmod: the sparse factorisation's and the bundle's tests with CHOLMOD (CI)
test-cholmod: install-cholmod
	LUNARSHAPE_SPARSE=cholmod $(BIN)/python -m pytest -q tests/test_cholesky.py tests/test_bundle_solver.py tests/test_bundle_orbit.py

install: $(STAMP)

## make demo: site IP-5 from simulated scans (rendered at ¼ scale, measured, reduced) to its contour
## chart and report under out/IP-5/
demo: $(STAMP)
	$(BIN)/lunarshape run IP-5 --from-scans --scale 0.25 --out $(OUT)/IP-5 --seed $(SEED)

## make test: the test suite (unit, estimator-on-synthetic-truth, CLI and Dask cluster tests), less
## the few marked slow (end-to-end measuring on rendered scans); make test-full runs those too
test: lint system-packages
	$(BIN)/python -m pytest -q -m "not slow"

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): pyproject.toml $(STAMP)
	$(BIN)/pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

## make docs: the documentation (Sphinx, numpydoc, pydata-sphinx-theme) into docs/_build/html, from
## clean (autosummary never deletes a removed module's page); every warning is an error
docs: $(DOCS_STAMP)
	rm -rf docs/_build docs/api/generated
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html

## make lint: the walls between the rooms (import-linter contracts in pyproject.toml)
lint: $(STAMP)
	$(BIN)/lint-imports

## make test-parallel: make test's suite on two processes (pytest-xdist, one file to a process):
## 239–255 s against 316 s in one (the same sitting, 2 cores); make test stays in one until it has
## run so in CI long enough to show it is not flaky
test-parallel: lint system-packages
	$(BIN)/python -m pytest -q -m "not slow" -n 2 --dist loadfile

test-full: $(STAMP)
	$(BIN)/python -m pytest -q

## make test-slow: only the tests marked slow (CI runs make test, then these)
test-slow: $(STAMP) system-packages
	$(BIN)/python -m pytest -q -m slow

## make fuzz: the mutation fuzz suite at length (FUZZ_EXAMPLES per command, default 500), its counts
## per file and class in out/fuzz/counts.json
FUZZ_EXAMPLES ?= 500
fuzz: $(STAMP)
	mkdir -p $(OUT)/fuzz
	LUNARSHAPE_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) LUNARSHAPE_FUZZ_REPORT=$(OUT)/fuzz/counts.json \
		$(BIN)/python -m pytest -q tests/test_fuzz.py
	$(BIN)/python -c "import json; [print(f'{n:5d}  {k}') for k, n in json.load(open('$(OUT)/fuzz/counts.json')).items() if ' exit ' in k]"

## make IP-5 etc.: one site of Jones' Table I
$(SITES): $(STAMP)
	$(BIN)/lunarshape run $@ --out $(OUT)/$@ --seed $(SEED)

## make sites: every site, then the figure fit over all of them (on Dask, local cluster)
sites: $(STAMP)
	$(BIN)/lunarshape batch $(SITES) --out $(OUT) --seed $(SEED)

## make regression: compare each site's mean radius with samples/regression.json
regression: $(STAMP)
	$(BIN)/lunarshape regression --out $(OUT)/regression

## make regression-accept: record the current results as the accepted ones (after an intended change)
regression-accept: $(STAMP)
	$(BIN)/lunarshape regression --out $(OUT)/regression --accept

## make bench: timings (medians) of the attitude fit and radii, and of the film reduction of one
## full-resolution photograph against decoding its files; the Apollo strip's adjustment (every
## constraint) at 100, 300 and 1000 frames, time and peak memory; written to out/bench/
bench: $(STAMP)
	$(BIN)/python bench/bench_attitude.py --out $(OUT)/bench
	$(BIN)/lunarshape -q simulate IP-5 --out $(OUT)/bench/film-site --seed $(SEED)
	$(BIN)/lunarshape -q render $(OUT)/bench/film-site --photos A10 --scale 1.0 --seed $(SEED)
	$(BIN)/python bench/bench_film.py $(OUT)/bench/film-site/scans/A10 --scale 1.0 --out $(OUT)/bench
	$(BIN)/python bench/strip.py scaling --frames 100 300 1000 --json $(OUT)/bench/strip_scaling.json

## make bench-scans: image to contour at ¼ scale — measuring time per photograph against its film
## reduction (IP-5), and the batch of three sites from scans on two local Dask workers against one
bench-scans: $(STAMP)
	$(BIN)/lunarshape -q simulate IP-5 --out $(OUT)/bench/scans-site --seed $(SEED)
	$(BIN)/lunarshape -q render $(OUT)/bench/scans-site --scale 0.25 --seed $(SEED)
	$(BIN)/python bench/bench_measure.py $(OUT)/bench/scans-site --scale 0.25 --json $(OUT)/bench/measure.json
	$(BIN)/python bench/bench_batch_scans.py --scale 0.25 --pairs 2 --json $(OUT)/bench/batch_scans.json

## make measure-sites: image to contour over the six sites at ¼ scale, the hard way (the truth moved
## out of the tree while measuring), truncated and exact times; against the truth (≈ 70 min)
measure-sites: $(STAMP)
	$(BIN)/python bench/measure_sites.py --times both --scale 0.25 --work $(OUT)/bench/measure-sites \
		--json $(OUT)/bench/measure_sites.json

## make film-site: a whole IP-5 site rendered at 25 µm (≈ 70 min on 2 cores), its film reduction
## against the renderer's truth, and the chain scans → attitude → radii against the measurement level
film-site: $(STAMP)
	$(BIN)/lunarshape -q simulate IP-5 --out $(OUT)/film-site --seed $(SEED) --exact-times
	$(BIN)/lunarshape -q render $(OUT)/film-site --seed $(SEED)
	$(BIN)/python bench/film_accuracy.py $(OUT)/film-site --json $(OUT)/film-site/film_accuracy.json
	$(BIN)/python bench/from_scans_accuracy.py $(OUT)/film-site --out $(OUT)/film-site-from-scans \
		--json $(OUT)/film-site/from_scans_accuracy.json

## make accuracy: every sample site against its truth (exact and truncated times), out/accuracy/
accuracy: $(STAMP)
	$(BIN)/python bench/site_accuracy.py --out $(OUT)/accuracy --seed $(SEED)

## make adjust-sites: every sample site reduced both ways, Jones' reduction and the bundle adjustment
## with Light's orbit constraint (attitude per sequence or per photograph), three seeds (≈ 1.5 min)
adjust-sites: $(STAMP)
	$(BIN)/python bench/adjust_sites.py --seeds 1 2 3 --json $(OUT)/bench/adjust_sites.json

## make bench-strip: the simulated Apollo 15 strip (60 frames), 100 draws of its errors adjusted with
## each set of Light's constraints: RMS errors, stated σ, their ratio and each constraint's gain (≈ 3 min)
bench-strip: $(STAMP)
	$(BIN)/python bench/strip.py montecarlo --trials 100 --frames 60 --json $(OUT)/bench/strip_montecarlo.json

clean:
	rm -rf $(OUT)

## make bench-bundle: our self-calibrating bundle adjustment against pycolmap's (Ceres) on one synthetic
## block of 1000 photographs and 100 000 points (same data, model, start and stopping rule), and our
## scaling from 100 to 10 000 photographs (30 points each, ≈ 6 GB at 10 000); written to out/bench/bundle*.json
bench-bundle: $(STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	$(BIN)/python bench/bench_bundle.py --photos 1000 --points 100000 --json $(OUT)/bench/bundle.json
	$(BIN)/python bench/bench_bundle.py --scaling 100 300 1000 3000 10000 --points-per-photo 30 --json $(OUT)/bench/bundle_scaling.json
