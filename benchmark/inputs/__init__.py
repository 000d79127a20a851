"""Stage 5, inputs: what a model sees (force image, mask, batches), the decoded-image cache and the data module."""
