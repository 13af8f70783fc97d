"""LeRobot policy plugins, one folder per method (see docs/ARCHITECTURE.md)."""
