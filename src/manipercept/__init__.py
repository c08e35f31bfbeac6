"""manipercept: perception for robot manipulation.

Stages (core, io, detect, estimate, ...) hold algorithms; ``pipelines`` composes them;
``sim`` is the PyBullet harness and the only module that knows PyBullet.
"""

__version__ = "0.1.0"
