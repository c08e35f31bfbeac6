"""The one error type for bad input: the CLI prints it on one line and exits with code 2."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Input that cannot be used: names the file (or option) and the problem.

    Args:
        source: the file, folder or option the problem is in.
        problem: what is wrong, as a short phrase.
    """

    def __init__(self, source: str | Path, problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
