"""Stage 1, scenes: the scene model (plain dataclasses), categories, geometry, and the scene sources (procedural rooms, SUN RGB-D)."""
