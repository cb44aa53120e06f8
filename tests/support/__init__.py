"""Helpers shared by the test tiers (fast, simulator, real autopilot)."""
