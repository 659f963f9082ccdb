"""formflight.core."""
