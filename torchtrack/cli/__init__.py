"""Command-line tools around the core pipeline."""
