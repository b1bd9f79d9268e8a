# pinnbot: `make demo` runs the main job, `make test` the tests. Both build .venv when missing.
PY      := .venv/bin/python
VENV    := .venv/.built
PYTEST_TIMEOUT ?= 600

.PHONY: demo test lint format test-fast up pki bench bench-deps soak docs clean browser-deps engine compose-up compose-down compose-clean test-compose

$(VENV): requirements.txt
	python3 -m venv .venv
	.venv/bin/pip install --quiet --upgrade pip
	.venv/bin/pip install --quiet -r requirements.txt
	touch $(VENV)

# The embedded stack, the RPA pipeline against it, out/demo/summary.json; exit 0 only if all passed.
demo: $(VENV)
	$(PY) -m services.stack.demo

# Every test tier (pure core, transport on loopback, real processes), the RPA acceptance run and
# the browser tier (rpa/console.robot in headless Chromium). On two workers (pytest-xdist), each
# file on one worker (its module fixtures, one stack, shared by its tests): most of an end-to-end
# test is waiting on processes, so the two overlap (fresh clone here: 11.5 min on one, 8 on two).
# TEST_WORKERS=0 runs it in this process, one test after another; the slowest 25 are listed.
# Tests marked `serial` (timing-sensitive failover) run afterwards, alone. `docs` first: the site
# builds with --strict (seconds), and tests/docs builds it again from the code.
# The project's bytecode first: with PYTHONDONTWRITEBYTECODE set (as on this machine) every
# process the suite starts would compile each module it imports anew (0.15-0.2 s of a 1 s start).
TEST_WORKERS ?= 2
test: $(VENV) browser-deps lint docs
	$(PY) -m compileall -q -j 0 services bench rpa tests >/dev/null
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=25 --timeout=$(PYTEST_TIMEOUT) -m "not serial" tests
	$(PY) -m pytest -q --durations=5 --timeout=$(PYTEST_TIMEOUT) -m serial tests

# ruff (pinned: its default rules change between releases) over the whole tree: the rules in
# pyproject.toml, and the formatting `ruff format` gives; mypy over the pure cores
# (services/common, services/kinematics: [tool.mypy]). `make format` applies ruff's fixes.
RUFF_VERSION := 0.17.8
MYPY_VERSION := 2.5.0
RUFF := .venv/.lint-ruff-$(RUFF_VERSION)-mypy-$(MYPY_VERSION)
$(RUFF): $(VENV)
	.venv/bin/pip install --quiet ruff==$(RUFF_VERSION) mypy==$(MYPY_VERSION)
	touch $(RUFF)

lint: $(RUFF)
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy

format: $(RUFF)
	.venv/bin/ruff check --fix .
	.venv/bin/ruff format .

# The pure-core tier alone: seconds, no processes.
test-fast: $(VENV)
	$(PY) -m pytest -q -m "not e2e" tests

# Zenoh router on tcp/127.0.0.1:7447, the five services (gateway on :8080), until Ctrl-C.
# Several robots: make up ROBOTS="arm0=planar2r arm1=planar2r:0.3,0.25 arm2=kuka_iiwa"
# Several pinn processes: make up PINN_REPLICAS=2
# Mutual TLS on the bus: make up TLS_DIR=out/pki (the certificates made first when missing, see
# `make pki`; the router then on tls/127.0.0.1:7447 with the access rules). Unset: plain TCP.
PINN_REPLICAS ?= 1
up: $(VENV)
	$(if $(TLS_DIR),$(PY) -m services.stack.pki $(TLS_DIR) >/dev/null && PINNBOT_ZENOH_TLS_DIR=$(abspath $(TLS_DIR))) $(PY) -m services.stack $(foreach r,$(ROBOTS),--robot $(r)) --pinn-replicas $(PINN_REPLICAS)

# The bus's CA and one key and certificate per identity (router, each service, observer) in
# TLS_DIR (services/stack/pki.py); what exists and is good is kept. Keys 0600, never in git
# (out/ is ignored). make pki TLS_DIR=out/pki PKI_ARGS="--rotate" makes all anew;
# PKI_ARGS="--router-name robot-host" adds a name the other host dials.
TLS_DIR_DEFAULT := out/pki
pki: $(VENV)
	$(PY) -m services.stack.pki $(or $(TLS_DIR),$(TLS_DIR_DEFAULT)) $(PKI_ARGS)

# Containers (docs/capabilities/containers.md): a Docker engine and Compose v2 installed and started if missing
# (deploy/engine.sh), the image built offline when no registry answers (deploy/compose.sh).
engine:
	deploy/engine.sh up >/dev/null

# The stack in containers, every service healthy; needs PINNBOT_API_TOKEN. Down keeps the volume.
# The bus is mutual TLS: the certificates are made in out/pki (PINNBOT_TLS_DIR) when missing.
compose-up: engine $(VENV)
	deploy/compose.sh up

compose-down:
	deploy/compose.sh down

# Down, and the volumes and images gone too.
compose-clean:
	deploy/compose.sh clean

# The container tier (tests/compose): build, up, the pipeline and the fault checks against the
# containers, then its project removed; stops the engine again if it started it.
test-compose: $(VENV)
	PINNBOT_COMPOSE_TIER=1 deploy/engine.sh run -- $(PY) -m pytest -q --timeout=1200 -p no:cacheprovider tests/compose tests/test_compose_robots.py tests/test_compose_replicas.py tests/test_compose_two_hosts.py

# The peer solvers the spatial IK bench compares against (bench/requirements.txt, pinned).
BENCH_DEPS := .venv/.bench-deps
$(BENCH_DEPS): $(VENV) bench/requirements.txt
	.venv/bin/pip install --quiet -r bench/requirements.txt
	touch $(BENCH_DEPS)

bench-deps: $(BENCH_DEPS)

bench: $(BENCH_DEPS)
	$(PY) -m bench

soak: $(VENV)
	$(PY) -m bench.soak

# The documentation site (mkdocs.yml, docs/) into out/site/, offline: mkdocs and mkdocs-material
# (requirements-docs.txt, pinned; not in the images) installed into .venv once; the reference
# pages (configuration, HTTP API, Zenoh keys) and the keyword library's Libdoc page generated from
# the code into docs/reference/ (git-ignored) by tools/docs_reference.py; --strict, so a broken
# link or anchor, or a page missing from the nav, fails the build (and `make test`). The Libdoc
# page is also copied to out/docs/PinnbotLibrary.html, where it was before the site. Seconds.
# Not `mkdocs build -q`: it drops the warnings that --strict counts, and a broken link passes.
DOCS_DEPS := .venv/.docs-$(shell sha256sum requirements-docs.txt | cut -c1-12)
$(DOCS_DEPS): $(VENV)
	.venv/bin/pip install --quiet -r requirements-docs.txt
	touch $(DOCS_DEPS)

docs: $(DOCS_DEPS)
	$(PY) -m tools.docs_reference docs/reference >/dev/null
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict
	mkdir -p out/docs
	cp out/site/reference/PinnbotLibrary.html out/docs/PinnbotLibrary.html

# Debian's chromium and chromium-driver for the browser tier; nothing to do when both are there.
browser-deps:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; else \
		echo "installing chromium and chromium-driver (apt)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; \
	fi

clean:
	rm -rf out .pytest_cache
