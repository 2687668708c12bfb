"""Scenario files (TOML), loaded by common.models.scenario.load_scenario."""
