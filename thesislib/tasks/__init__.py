"""Task glue of each chapter: datasets to batches, losses, train and evaluate functions, CLI commands."""
