"""The SMP engine: motion data, the diffusion prior, the SMP reward, simulation and RL.

Nothing in this package imports Qt or OpenGL; it runs in a script, a worker process,
a Ray task or a notebook alike.
"""
