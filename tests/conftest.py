"""Tests write only to temporary folders: the generated MAVLink dialect and Rerun's
files go under a session temp dir instead of the user's home."""

import os
import tempfile

_HOME = tempfile.mkdtemp(prefix="redimu-tests-")
for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
    os.environ[var] = os.path.join(_HOME, var.lower())
