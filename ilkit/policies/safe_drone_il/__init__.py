"""Safe and robust IL for drone navigation (residual MLP, safety critic, barrier + CVaR), as a LeRobot plugin."""

from ilkit.policies.safe_drone_il.configuration_safe_drone_il import SafeDroneILConfig

__all__ = ["SafeDroneILConfig"]
