"""What an episode and a sidecar are: readers, the MCAP writer, sidecars and the task registry."""
