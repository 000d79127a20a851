"""Stage 4, data: the on-disk format and its readers (format), the builder (build), verification, info and show."""
