"""The PyBullet harness: world, sensors with noise, robots, grippers, generated models, scenarios.

The only package that imports PyBullet.
"""

import os as _os
import sys as _sys


def _import_pybullet_quietly() -> None:
    # PyBullet's C extension prints its build time to stdout on import; keep stdout for results.
    _sys.stdout.flush()
    saved = _os.dup(1)
    devnull = _os.open(_os.devnull, _os.O_WRONLY)
    try:
        _os.dup2(devnull, 1)
        import pybullet  # noqa: F401
    finally:
        _os.dup2(saved, 1)
        _os.close(devnull)
        _os.close(saved)


_import_pybullet_quietly()
