"""The drone-racing world: PyFlyt's QuadX in pybullet, gates on a circular track, a camera.

PyFlyt is imported here with numba's JIT off. It decorates its PID controllers (numba
jitclasses, which numba cannot cache on disk) and motor models with numba, and every process
compiled them afresh before its first flight: about 5 s for each worker and stage process.
Called from Python a few times per control step, the compiled versions are no faster than
plain NumPy, and both fly the same trajectories bit for bit (tests/test_world.py). numba reads
the setting when a decorator runs, so only PyFlyt's modules, decorated here, are affected.
"""

from typing import Any

import numba

from pipeline.sim.quiet import quiet_fd

with quiet_fd(2):
    import pybullet  # noqa: F401  (prints its build time to stderr on import)

_numba_settings: Any = numba.config  # set from the environment at import: untyped
_jit_was_disabled = _numba_settings.DISABLE_JIT
_numba_settings.DISABLE_JIT = True
try:
    import PyFlyt.core  # noqa: F401
finally:
    _numba_settings.DISABLE_JIT = _jit_was_disabled
