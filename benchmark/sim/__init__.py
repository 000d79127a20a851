"""Stage 2, simulation: the pybullet adapter (physics) and the TinyRenderer (RGB, depth, instances)."""
