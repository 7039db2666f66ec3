"""Episodes to training samples: streams, latency-masked keyframes, the frame cache."""
