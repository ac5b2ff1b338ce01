# One command runs every check; .ci/run calls the same steps.
.PHONY: check lint test slow bench demo paper

check: lint test

lint:
	ruff check .

test:
	python -m pytest -n 2 -q

slow:
	python -m pytest -m slow -q

bench:
	python benchmarks/bench_flight.py
	python benchmarks/bench_core.py
	python benchmarks/bench_env.py
	python benchmarks/bench_evaluate.py

demo:
	uav-subsume demo --out out/demo

paper:
	uav-subsume evaluate --scenario paper --episodes 50 --workers 2 --figures --out out/paper
