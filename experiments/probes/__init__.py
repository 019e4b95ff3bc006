"""One-off studies: each answers one question about the copilot, the policies or a baseline, and
writes its folder under ``results/``. Run as ``python experiments/probes/<script>.py``."""
