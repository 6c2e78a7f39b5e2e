"""Graph-diffusion in-context policy (pure JAX) and executors."""
