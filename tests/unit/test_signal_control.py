"""Signals that pause / resume / stop a service: the lock-free :class:`SignalSwitch` survives a storm of
alternating signals (handlers that flip a ``threading.Event`` deadlock or overflow the stack there), and
the benchmark's :class:`FlowControl` re-sends the state it wants and counts a sampler that stopped
publishing."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from pdmp_services.bench_zenoh import FlowControl

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="POSIX signals")

_CHILD = textwrap.dedent("""
    import signal, sys, threading
    sys.setswitchinterval(1e-6)  # switch threads often: a handler then lands inside locked code
    from pdmp_services.common import SignalSwitch
    sw = SignalSwitch(on=(signal.SIGUSR1,), off=(signal.SIGUSR2,))
    assert sw.install()
    threading.Thread(target=lambda: [None for _ in iter(int, 1)], daemon=True).start()  # wants the GIL
    print("ready", flush=True)
    n = 0
    while True:
        n += 1
        if n % 5000 == 0:
            print(int(sw.value), flush=True)
""")


def _lines(fd: int, timeout: float) -> list[bytes]:
    r, _, _ = select.select([fd], [], [], timeout)
    return os.read(fd, 1 << 16).split() if r else []


def _reaches(fd: int, pid: int, sig: int, want: bytes, timeout: float = 10.0) -> bool:
    """Send ``sig`` every 0.1 s (as FlowControl re-sends: a storm's signals still pending run in number
    order, so one signal alone may be undone by an older pending one) until the child reports ``want``."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        os.kill(pid, sig)
        got = _lines(fd, 0.1)
        if got and got[-1] == want:
            return True
    return False


def test_signal_switch_survives_a_storm_of_alternating_signals(tmp_path):
    err = open(tmp_path / "child.err", "wb")  # noqa: SIM115 - the child's for its life
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.Popen([sys.executable, "-c", _CHILD], stdout=subprocess.PIPE, stderr=err, env=env)
    try:
        fd = p.stdout.fileno()
        assert _lines(fd, 30.0)[:1] == [b"ready"]
        sent, last_beat, t_end = 0, time.monotonic(), time.monotonic() + 2.0
        while time.monotonic() < t_end:
            os.kill(p.pid, signal.SIGUSR1)
            os.kill(p.pid, signal.SIGUSR2)
            sent += 2
            if _lines(fd, 0.0002):
                last_beat = time.monotonic()
            assert time.monotonic() - last_beat < 1.5, f"the child stopped after {sent} signals"
        assert p.poll() is None
        # after the storm the signals still set and clear the switch
        assert _reaches(fd, p.pid, signal.SIGUSR1, b"1")
        assert _reaches(fd, p.pid, signal.SIGUSR2, b"0")
        assert _reaches(fd, p.pid, signal.SIGUSR1, b"1")
    finally:
        p.kill()
        p.wait()
        err.close()
    assert (tmp_path / "child.err").read_bytes() == b""


def test_flow_control_toggles_resends_and_counts_stalls():
    f = FlowControl(reassert_s=0.25, stall_s=5.0)
    assert not f.paused
    assert f.decide(0.0, True, 0) == signal.SIGUSR2  # running already: the first call re-asserts it
    assert f.decide(0.1, True, 1) is None
    assert f.decide(0.2, False, 2) == signal.SIGUSR1 and f.paused and f.toggles == 1
    assert f.decide(0.3, False, 2) is None
    assert f.decide(0.46, False, 2) == signal.SIGUSR1  # 0.25 s on: the current state again
    assert f.decide(0.5, True, 2) == signal.SIGUSR2 and not f.paused and f.toggles == 2
    # asked to run with no batch arriving: one stall after 5 s, counted once
    assert [f.decide(t, True, 2) for t in (1.0, 5.4)].count(signal.SIGUSR2) == 2 and f.stalls == 0
    f.decide(5.6, True, 2)
    f.decide(9.0, True, 2)
    assert f.stalls == 1
    f.decide(9.1, True, 3)  # a batch: the sampler publishes again
    f.decide(12.0, True, 3)
    assert f.stalls == 1
    f.decide(12.1, False, 3)  # paused (bucket full) is never a stall
    f.decide(30.0, False, 3)
    assert f.stalls == 1
    f.decide(30.1, True, 3)
    f.decide(35.2, True, 3)
    assert f.stalls == 2
