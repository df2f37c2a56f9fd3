"""Scenarios: what is in the world for a mission (objects, fixtures, the pick and place poses) and
which sensors fly it. Loaded from small TOML files (:mod:`.scenario`); ``grasp.toml`` is packaged."""
