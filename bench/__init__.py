"""Benchmarks, each a script (`python bench/sim.py`), and what they share."""
