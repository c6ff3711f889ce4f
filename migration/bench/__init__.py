"""Benchmarks, run by hand: ``python -m migration.bench {env,lbm,sac,train} [--json FILE]``,
and ``python -m migration.bench report``, which writes docs/benchmarks.md from the records."""
