"""The drone-racing world: PyFlyt's QuadX in pybullet, gates on a circular track, a camera."""
