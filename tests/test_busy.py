"""tools/busy.py, behind `make test-stress`: the command runs beside one spinner per worker, its
exit status comes back, and no spinner outlives it."""

import subprocess
import sys
from pathlib import Path

from tests import leftovers

BUSY = Path(__file__).parent.parent / "tools" / "busy.py"
SIBLINGS = """
import os, sys
def parent_of(pid):
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1]
    except OSError:  # gone while we looked
        return None
kin = [p for p in os.listdir("/proc") if p.isdigit() and parent_of(p) == str(os.getppid())]
sys.exit(len(kin))
"""
"""A command that exits with the number of its parent's children, itself included."""


def test_the_command_runs_beside_the_spinners_and_none_is_left():
    before = leftovers.snapshot()
    done = subprocess.run([sys.executable, str(BUSY), "--workers", "2", "--", sys.executable, "-c", SIBLINGS])
    assert done.returncode == 3, "the command and two spinners, all children of busy.py"
    assert leftovers.left_behind(before, timeout_s=5).processes == {}
