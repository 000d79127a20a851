"""Stage 8, evaluation: the metrics, predictions files, the rule floors of every run, and the figures."""
