"""The bake lock: exclusive, stale-lock detection."""
import json
import os
import subprocess
import sys

import pytest

from gsmap.anchors.lock import folder_lock
from gsmap.errors import LockedError


def test_second_holder_refused_and_released(tmp_path):
    with folder_lock(tmp_path) as p:
        assert json.loads(p.read_text())["pid"] == os.getpid()
        with pytest.raises(LockedError, match="another bake holds the lock"):
            with folder_lock(tmp_path):
                pass
    assert not (tmp_path / ".lock").exists()
    with folder_lock(tmp_path):
        pass


def test_live_process_lock_refused(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        import socket

        (tmp_path / ".lock").write_text(json.dumps({"pid": proc.pid, "host": socket.gethostname()}))
        with pytest.raises(LockedError, match=f"pid {proc.pid}"):
            with folder_lock(tmp_path):
                pass
    finally:
        proc.kill()
        proc.wait()
    # now its owner is dead: stale, taken over
    with folder_lock(tmp_path) as p:
        assert json.loads(p.read_text())["pid"] == os.getpid()
