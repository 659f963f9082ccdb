"""formflight.scenario."""
