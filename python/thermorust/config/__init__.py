"""User files: the plant configuration, the scenario schema, the controller settings, shipped scenarios."""
