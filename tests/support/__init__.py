"""Loopback fakes of external services (VLM servers) for tests and benchmarks."""
