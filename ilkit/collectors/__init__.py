"""Simulator collectors: `highway` (highway-env driving scenarios)."""
