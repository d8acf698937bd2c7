"""``limbd.host.proc_fds``: a process's open files, read from ``/proc``."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

from limbd.host.proc_fds import open_files, pids


def test_a_file_this_process_opens_is_listed_with_its_fd(tmp_path) -> None:
    path = tmp_path / "held"
    with path.open("w") as f:
        assert (f.fileno(), str(path)) in set(open_files())
        assert (f.fileno(), str(path)) in set(open_files(os.getpid()))
    assert str(path) not in {target for _fd, target in open_files()}


def test_another_process_and_its_socket_are_seen() -> None:
    with socket.socket() as s:
        inode = os.fstat(s.fileno()).st_ino
        assert f"socket:[{inode}]" in {target for _fd, target in open_files()}
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        assert child.pid in pids() and os.getpid() in pids()
        assert any(target.startswith("pipe:[") for _fd, target in open_files(child.pid))
    finally:
        child.communicate(b"")
    assert child.pid not in pids()
    assert list(open_files(child.pid)) == [], "a process that is gone holds nothing"
