"""formflight.results."""
