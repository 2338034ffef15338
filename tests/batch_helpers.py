"""Objects for the batch tests that worker processes must import by name (spawned workers
unpickle them)."""

from __future__ import annotations

import os


class ExitingConfig:
    """A stand-in run config whose ``dataset`` attribute ends the worker process abruptly, as a
    native crash or an out-of-memory kill would."""

    @property
    def dataset(self):
        os._exit(3)
