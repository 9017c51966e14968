"""Benchmarks: one script per figure, each prints a table (``run_all.py`` runs them all)."""
