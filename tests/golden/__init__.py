"""NumPy golden implementations: plain loops, the paper's equations written literally."""
