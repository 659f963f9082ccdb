"""formflight.runtime."""
