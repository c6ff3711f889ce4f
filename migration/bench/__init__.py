"""Benchmarks, run by hand: ``python -m migration.bench {lbm,train} [--json FILE]``."""
