"""Benchmarks that reproduce papers' experiments (`ilkit bench ...`)."""
