"""The check that a multi-process test leaves nothing behind finds what a test leaves."""

import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from tests import leftovers


def test_a_process_left_running_is_found_and_killed():
    before = leftovers.snapshot()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        left = leftovers.left_behind(before, timeout_s=0.2)
        assert child.pid in left.processes and "time.sleep(60)" in left.processes[child.pid]
        leftovers.clean_up(left)
        assert child.wait(5) != 0
        assert leftovers.left_behind(before, timeout_s=0.2).processes == {}
    finally:
        child.kill()
        child.wait()


def test_a_port_left_listening_is_found_and_one_closed_is_not():
    before = leftovers.snapshot()
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        assert leftovers.left_behind(before, timeout_s=0.1).sockets == {f"tcp 127.0.0.1:{port}"}
    assert leftovers.left_behind(before, timeout_s=0.1).sockets == frozenset()


def test_a_process_that_exits_in_its_grace_time_is_not_left():
    before = leftovers.snapshot()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"])
    assert leftovers.left_behind(before, timeout_s=10).processes == {}
    child.wait()


def test_a_temporary_folder_left_is_found_and_removed():
    before = leftovers.snapshot()
    folder = Path(tempfile.mkdtemp(prefix="llmdrone-left-"))
    (folder / "journal").write_text("x")
    left = leftovers.left_behind(before, timeout_s=0.1)
    assert left.temp_files == {str(folder)}
    leftovers.clean_up(left)
    assert not folder.exists()


def test_the_run_has_a_temporary_folder_of_its_own_that_child_processes_use_too():
    code = "import tempfile; print(tempfile.gettempdir())"
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert child.stdout.strip() == tempfile.gettempdir()
    assert Path(tempfile.gettempdir()).name.startswith("llmdrone-test-tmp-")
