"""The diffusion-transformer policy, its sampler, and a trained policy loaded to act."""
