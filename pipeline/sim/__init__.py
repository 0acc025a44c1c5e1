"""The drone-racing world: PyFlyt's QuadX in pybullet, gates on a circular track, a camera."""

from pipeline.sim.quiet import quiet_fd

with quiet_fd(2):
    import pybullet  # noqa: F401  (prints its build time to stderr on import)
