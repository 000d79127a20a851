"""Stage 7, training: the run config and profiles, the Lightning recipe, and `forscene-bench run` (train, test, track)."""
