"""ilkit: dataset-centric offline imitation learning on LeRobot."""

__version__ = "0.1.0"
