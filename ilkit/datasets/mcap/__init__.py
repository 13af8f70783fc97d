"""MCAP import (`ilkit import mcap`) and export (`ilkit export mcap`); see docs/MCAP.md."""
