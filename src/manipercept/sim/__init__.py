"""The PyBullet harness: world, sensors with noise, robots, grippers, generated models, scenarios.

The only package that imports PyBullet.
"""

import os as _os
import sys as _sys


def _import_pybullet_quietly() -> None:
    # PyBullet prints its build time on import; keep the CLI's output to results.
    for stream in (_sys.stdout, _sys.stderr):
        stream.flush()
    saved = {fd: _os.dup(fd) for fd in (1, 2)}
    devnull = _os.open(_os.devnull, _os.O_WRONLY)
    try:
        for fd in saved:
            _os.dup2(devnull, fd)
        import pybullet  # noqa: F401

        for stream in (_sys.stdout, _sys.stderr):
            stream.flush()
    finally:
        for fd, copy in saved.items():
            _os.dup2(copy, fd)
            _os.close(copy)
        _os.close(devnull)


_import_pybullet_quietly()
