# Two commands: `make demo` runs the main job, `make test` runs every test. Both install what they need.
VENV   ?= .venv
PY     := $(VENV)/bin/python
AMPS   := $(VENV)/bin/amps
STAMP  := $(VENV)/.installed

.PHONY: demo demo-web experiment study bench-study bench-lanes test test-fast docs bench bench-startup bench-bus bench-replay bench-math paper system-deps compose-keys image image-base compose screenshots clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test,datasets,foxglove]'
	$(PY) -m compileall -q amps schemas services replay study  # each of a session's six processes starts ~40 ms sooner
	touch $(STAMP)

# The main job: a whole session over Zenoh (embedded router, one process per service), recorded to MCAP.
demo: $(STAMP)
	$(AMPS) up --algorithm amps --schedule two-sessions --episodes 100 --seed 0 --session demo \
		--record recordings/demo.mcap --overwrite --json recordings/demo.json

# Be the teacher: a session taught at a web page (open the URL it prints).
demo-web: $(STAMP)
	$(AMPS) up --teacher web --algorithm amps --schedule 0-29 --episodes 40 --seed 0 --session web \
		--record recordings/web.mcap --overwrite --json recordings/web.json

# The in-process experiment behind the README figure and table.
experiment: $(STAMP)
	$(AMPS) experiment --schedule two-sessions --algorithms amps,ps,q --runs 100 --episodes 100 --seed 0 \
		--json results/two-sessions.json --plot docs/two-sessions.png

paper: $(STAMP)
	$(AMPS) experiment --paper --runs 100 --episodes 100 --seed 0 --out results/paper

# The study without people: 10 simulated participants over the bus, then the study's analysis.
study: $(STAMP)
	rm -rf recordings/study-simulated
	$(AMPS) study simulate --participants 10 --seed 0 --folder recordings/study-simulated
	$(AMPS) study analyze recordings/study-simulated --runs 100 --to-episode 150 --out results/study-simulated

bench-study: $(STAMP)
	$(PY) bench/study.py

bench-lanes: $(STAMP)
	$(PY) bench/lanes.py

# Credentials and access control of the docker-compose deployment (secrets in docker-compose.yml).
compose-keys: $(STAMP)
	$(AMPS) keys deploy/keys --session compose --users-path /run/secrets/zenoh-users --router-listen tcp/0.0.0.0:7447

# The image of docker-compose (every service and the router): on python:3.11-slim where an image
# registry answers, else on a base made from Debian's packages (deploy/base-image.sh, debootstrap).
AMPS_BASE ?= amps-base:bookworm
image-base:
	deploy/base-image.sh $(AMPS_BASE)

image:
	@if docker pull -q python:3.11-slim >/dev/null 2>&1; then base=python:3.11-slim; \
	else echo "python:3.11-slim cannot be pulled: building on a base from Debian's packages"; \
		deploy/base-image.sh $(AMPS_BASE) && base=$(AMPS_BASE); fi; \
	AMPS_BASE=$$base docker-compose build

# One session in containers (README, "Deploying"): exit code 0 when the recording is complete.
# The credentials are made once (amps keys refuses a folder that holds some).
compose: deploy/keys/router.json5 image
	docker-compose up --exit-code-from recorder

deploy/keys/router.json5:
	$(MAKE) compose-keys

# Debian packages the tests use: docker-compose and docker.io (the compose files validated, then run
# by a Docker engine the test starts), debootstrap (the image's base without a registry), iptables
# and nftables (the engine's networks, and what it leaves removed), chromium (the web teacher's
# page, driven by Playwright; its own browser download is not used) and openssl (certificates for
# the TLS test).
SYSTEM_DEPS := docker-compose:docker-compose dockerd:docker.io debootstrap:debootstrap iptables:iptables nft:nftables \
	chromium:chromium openssl:openssl
system-deps:
	@missing=""; for pair in $(SYSTEM_DEPS); do command -v $${pair%%:*} >/dev/null || missing="$$missing $${pair##*:}"; done; \
	if [ -n "$$missing" ]; then \
		echo "installing Debian's$$missing"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; fi

# The whole suite on parallel workers (pytest-xdist), a test file to a worker (its fixtures made once): the Docker
# engine and the network namespaces are each one file, and the longest tiers start first, in the order
# tests/conftest.py sorts them (not xdist's own, by number of tests, which starts the three Docker tests last).
TEST_WORKERS ?= 3
test: $(STAMP) system-deps
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=15

# The fast tier for your own loop (the tests that run in process: `-m unit`); `make test` runs all.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m unit

# The README's pictures of the web pages (teacher, watcher, survey, study), taken by the browser tests.
screenshots: $(STAMP) system-deps
	AMPS_SCREENSHOTS=1 $(PY) -m pytest -q tests/test_web.py tests/test_study.py

# The documentation site (mkdocs-material), built in strict mode into site/: open site/index.html.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(PY) bench/bench_experiment.py

bench-startup: $(STAMP)
	$(PY) bench/bench_startup.py

bench-bus: $(STAMP)
	$(PY) bench/bench_bus.py

bench-replay: $(STAMP)
	$(PY) bench/bench_replay.py

# What CPU-independent exp and log cost: the --paper set with amps.core.ieeemath against numpy's own kernels.
bench-math: $(STAMP)
	$(PY) bench/bench_math.py

clean:
	rm -rf $(VENV) results site .pytest_cache
