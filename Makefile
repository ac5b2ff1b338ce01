# One command runs every check; .ci/run calls the same steps.
.PHONY: check lint test slow bench demo

check: lint test

lint:
	ruff check .

test:
	python -m pytest -n 2 -q

slow:
	python -m pytest -m slow -q

bench:
	python benchmarks/bench_dynamics.py
	python benchmarks/bench_wind.py

demo:
	uav-subsume demo --out out/demo
