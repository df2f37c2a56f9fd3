"""Instance leases: real lock files, real sockets, real processes leasing at the same time."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from atdm_sitl.campaign.ports import instance_ports, lease_instance, try_lease
from atdm_sitl.errors import DeadlineError

_HOLDER = """
import sys, time
from pathlib import Path
from atdm_sitl.campaign.ports import lease_instance
lease = lease_instance(range(int(sys.argv[2]), int(sys.argv[3])), deadline_s=20, directory=Path(sys.argv[1]))
print(lease.instance, flush=True)
sys.stdin.readline()  # hold until told to go
"""


def _holder(directory, lo, hi):
    return subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(directory), str(lo), str(hi)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )


def _finish(proc):
    proc.stdin.close()
    proc.wait(timeout=20)
    proc.stdout.close()


def test_two_processes_leasing_at_once_get_different_instances(tmp_path):
    procs = [_holder(tmp_path, 40, 43) for _ in range(2)]
    try:
        got = [int(p.stdout.readline()) for p in procs]
        assert len(set(got)) == 2 and set(got) <= {40, 41, 42}
        # While both hold theirs, this process gets the third one, and no more.
        with lease_instance(range(40, 43), deadline_s=5, directory=tmp_path) as mine:
            assert mine.instance not in got
            with pytest.raises(DeadlineError, match="no free instance among 40..42"):
                lease_instance(range(40, 43), deadline_s=0.3, directory=tmp_path)
    finally:
        for p in procs:
            _finish(p)


def test_a_dead_holders_lease_is_free_again(tmp_path):
    proc = _holder(tmp_path, 44, 45)
    try:
        assert int(proc.stdout.readline()) == 44
        assert try_lease(44, tmp_path) is None
    finally:
        proc.kill()
        proc.wait(timeout=20)
        proc.stdout.close()
        proc.stdin.close()
    lease = lease_instance([44], deadline_s=5, directory=tmp_path)
    assert lease.instance == 44
    lease.release()


def test_overlapping_ranges_are_leased_by_port(tmp_path):
    # Instance 52's API port 14592 is instance 42's ground port 14550 + 42.
    assert ("udp", 14592) in instance_ports(52) and ("udp", 14592) in instance_ports(42)
    with lease_instance([52], deadline_s=1, directory=tmp_path):
        assert try_lease(42, tmp_path) is None
    lease = try_lease(42, tmp_path)
    assert lease is not None
    lease.release()


def test_a_bound_port_is_not_leased_and_nothing_is_held_after_a_refusal(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 14540 + 47))
        assert try_lease(47, tmp_path) is None
        # The refusal held nothing: the TCP port's lock is free for another leaser.
        t0 = time.monotonic()
        with pytest.raises(DeadlineError):
            lease_instance([47], deadline_s=0.2, directory=tmp_path)
        assert time.monotonic() - t0 < 5
    with lease_instance([47], deadline_s=1, directory=tmp_path) as lease:
        assert lease.held
    assert not lease.held
