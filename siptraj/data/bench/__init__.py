"""The synthetic driving benchmark: seeded scenes, sensor-like BEV, cached splits."""
