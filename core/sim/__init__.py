"""The vectorized MuJoCo humanoid env: scene building, batched stepping, observations, state init."""
