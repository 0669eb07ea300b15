"""The one exception of the map format."""
from __future__ import annotations


class MapFormatError(ValueError):
    """A map (folder, file or archive) breaks the format.

    ``file`` names the offending file (relative to the map folder, e.g. ``"points.npy"``, or
    the archive/folder path itself); ``problem`` says what is wrong with it. ``str(err)`` is
    ``"<file>: <problem>"``.
    """

    def __init__(self, file: str, problem: str):
        super().__init__(f"{file}: {problem}")
        self.file = str(file)
        self.problem = problem

    def __reduce__(self):  # keep pickling (multiprocessing, job queues) working
        return (type(self), (self.file, self.problem))
