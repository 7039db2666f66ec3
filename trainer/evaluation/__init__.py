"""Closed-loop evaluation in simulation: rollouts, shifts, online keyframe detectors,
diagnostic probes, and the deployment runtime."""
