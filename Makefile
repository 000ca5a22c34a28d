# The two commands of the README: `make demo` and `make test`. Both set up .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=
ARGS ?=

.PHONY: setup setup-metaworld setup-sb3 warm test demo lock clean

setup:
	@scripts/setup.sh

# Optional: Meta-World without its dependencies (it pins mujoco==3.3.0; see requirements-metaworld.txt).
setup-metaworld: setup
	$(VENV)/bin/pip install --no-deps -r requirements-metaworld.txt

# Optional: Stable-Baselines3 for bench/bench_sb3.py only, without its dependencies (see requirements-sb3.txt).
setup-sb3: setup
	$(VENV)/bin/pip install --no-deps -r requirements-sb3.txt

# The projection's compiled kernels (numba, cached next to the source): about 20 s on a machine's
# first use, then 1-2 s to load; done here so that no test or training step pays for it.
warm: setup
	@$(PY) -c "from trpl_ros.learning.projections.trust_region_layer import warm_up; print(f'warm: projection kernels ready ({warm_up():.1f} s)')"

test: warm
	@scripts/ros_sandbox.sh $(PY) -m pytest test $(PYTEST_ARGS)

demo: warm
	@scripts/ros_sandbox.sh $(PY) -m trpl_ros.cli.demo $(ARGS)

lock:
	$(PY) -m pip freeze --exclude-editable | { echo "# The full resolved set (pip freeze of a fresh install of requirements-dev.txt), used as"; echo "# constraints by scripts/setup.sh. Regenerate with: make lock"; cat; } > requirements.lock

clean:
	rm -rf $(VENV) build install log .pytest_cache
