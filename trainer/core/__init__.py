"""The trainer's base: its settings, plain records, checkpoints and provenance."""
