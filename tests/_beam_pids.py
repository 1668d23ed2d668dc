"""A labelling unit for tests/test_world_labels.py that records which process ran it.

Beam's multi_processing workers are fresh interpreters: they import this module by name, so the
test puts tests/ on their PYTHONPATH.
"""

import os


def record_pid(unit) -> None:
    """Writes an empty file <GSJ_TEST_PID_DIR>/<unit>.<pid>."""
    open(os.path.join(os.environ["GSJ_TEST_PID_DIR"], f"{unit}.{os.getpid()}"), "w").close()
