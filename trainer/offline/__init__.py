"""Offline evaluation of a run on recorded episodes (no simulator)."""
