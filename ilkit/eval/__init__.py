"""Closed-loop evaluation and visualisation (Rerun)."""
