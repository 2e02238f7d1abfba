# Set-up is part of every target: a fresh machine needs only python3.11 and network access to PyPI.
PY ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	# headless MAVProxy for tests/integration/test_vehicle_mavproxy.py (see pyproject.toml)
	$(VENV)/bin/pip install --quiet --no-deps 'MAVProxy>=1.8.75,<1.9'
	touch $(STAMP)

# The main job: SITL of the paper mission, autopilot and simulator as two processes over
# MAVLink (UDP) and DroneCAN (udp_multicast), in lockstep over the links: the simulator steps
# when the autopilot's command for each sample has arrived, so the result does not depend on
# the machine's load (docs/sitl.md). Free-running at a fixed speed-up: hil run ... --speed 12.
run: $(STAMP)
	$(VENV)/bin/hil run configs/scenarios/paper_prediction.yaml --links-lockstep --out out/paper_prediction

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python tools/bench.py --json

clean:
	rm -rf $(VENV) out
