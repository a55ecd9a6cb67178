"""Truth-model simulation: scenarios (YAML), ballistic trajectory, truth and sensor models.

Typical use::

    from rocket_ads.simulation import load_scenario, simulate
    flight = simulate(load_scenario("imef", {"duration_s": 60}), seed=2)
"""

from rocket_ads.simulation.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_overrides,
    scenario_from_dict,
    scenario_to_dict,
)
from rocket_ads.simulation.simulator import SimDetails, simulate, simulate_with_details
from rocket_ads.simulation.trajectory import Trajectory, shaped_trajectory

__all__ = [
    "Scenario",
    "ScenarioError",
    "SimDetails",
    "Trajectory",
    "load_scenario",
    "parse_overrides",
    "scenario_from_dict",
    "scenario_to_dict",
    "shaped_trajectory",
    "simulate",
    "simulate_with_details",
]
