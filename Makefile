# The two commands a new user needs (README): `make demo` and `make test`.
# Both run envs/setup.sh first, which is idempotent (a no-op once the machine is set up).
.PHONY: setup demo test lint clean-demo

setup:
	bash envs/setup.sh

demo: setup
	.venv/bin/jointmap demo --workdir demo

test: setup
	.venv/bin/python -m pytest -q

lint: setup
	.venv/bin/ruff check . && .venv/bin/ruff format --check . && .venv/bin/snakefmt --check Snakefile rules

clean-demo:
	rm -rf demo
