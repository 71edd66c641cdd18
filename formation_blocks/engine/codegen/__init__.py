"""Generated C: ``simd`` (vectorised swarm kernels, the private compile cache) and
``cstep`` (the whole integration step of a small model, correction QP inside)."""
