"""Simulated world, robot and sensors; device emulators that speak the real protocols."""
