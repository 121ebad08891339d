"""A physically based UWB simulator: rooms of boxes, an image-method + IEEE 802.15.4a channel,
a DW1000-like receiver, fingerprint campaigns and robot trajectories. See the README."""

from data.sim.load import load_scenario
from data.sim.scenario import BUILTIN, Scenario
from data.sim.simulate import PATHS, simulate_campaign, simulate_trajectory

__all__ = ["BUILTIN", "PATHS", "Scenario", "load_scenario", "simulate_campaign", "simulate_trajectory"]
