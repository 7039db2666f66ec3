"""The training loop and the run folder it writes (metrics, preemption, validation)."""
