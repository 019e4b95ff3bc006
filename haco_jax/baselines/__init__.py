"""Baselines (SAC-RS, BC) sharing HACO networks, buffer, loop and evaluation."""
