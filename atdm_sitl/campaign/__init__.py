"""Campaigns: many sessions as one experiment (sweeps and Monte Carlo of missions and studies)."""
