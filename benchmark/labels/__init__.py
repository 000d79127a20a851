"""Stage 3, labels: the 17 directions + stop and the quantiser (directions), and the sampled pushes (forces)."""
