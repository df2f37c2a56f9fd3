"""Host-side drivers: what would run on the arm's computer against the real actuators."""
