"""`panovine bus monitor` never shows stale data as live: against `panovine firmware-sim` in its own process,
frozen (SIGSTOP) and resumed, killed and restarted, and killed for good; each as a user would meet it,
through the monitor's --json lines and its exit status."""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Callable

import pytest

from host_bus_support import wait_until

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None, reason="the native firmware build needs cmake")
PANOVINE = [sys.executable, "-m", "panovine"]


def start_sim(link: Path, nodes: int = 6) -> subprocess.Popen:
    proc = subprocess.Popen([*PANOVINE, "firmware-sim", "--nodes", str(nodes), "--link", str(link), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_until(lambda: (link.is_symlink() and os.path.exists(link)) or proc.poll() is not None, 120, "the simulator's pty")
    assert proc.poll() is None, proc.stderr.read()
    return proc


class Monitor:
    """`panovine bus monitor --json` in its own process; its lines parsed as they come."""

    def __init__(self, link: Path, give_up: float):
        self.proc = subprocess.Popen([*PANOVINE, "bus", "monitor", "--port", str(link), "--json", "--refresh", "20",
                                      "--timeout", "5", "--give-up", str(give_up)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[dict] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def wait_for(self, found: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """The first line (from here on) that `found` accepts; AssertionError naming `what` otherwise."""
        def next_match():
            while True:
                try:
                    line = self.lines.get_nowait()
                except queue.Empty:
                    return None
                if found(line):
                    return line
        return wait_until(next_match, timeout, what)

    def state(self, found: Callable[[dict], bool], timeout: float, what: str) -> dict:
        return self.wait_for(lambda line: "cycle" in line and found(line), timeout, what)

    def event(self, name: str, timeout: float) -> dict:
        return self.wait_for(lambda line: line.get("event") == name, timeout, f"the {name} event")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def all_live(state: dict, count: int) -> bool:
    return state["link"]["state"] == "up" and all(n["state"] == "live" for n in state["nodes"][:count])


@pytest.fixture
def cleanup():
    procs: list = []
    yield procs
    for proc in procs:
        if isinstance(proc, Monitor):
            proc.close()
        elif proc.poll() is None:
            proc.kill()  # SIGKILL ends a stopped process too
            proc.wait(timeout=10)


def test_a_frozen_lead_is_shown_stale_and_back_when_it_resumes(tmp_path, cleanup, ctrl_c):
    link = tmp_path / "lead"
    sim = start_sim(link, nodes=4)
    cleanup.append(sim)
    monitor = Monitor(link, give_up=60)
    cleanup.append(monitor)
    live = monitor.state(lambda s: all_live(s, 4), 30, "every node live")
    # Nodes 5 and 6 were never heard of: absent, with no age (not 4294967.295 ms).
    assert [(n["state"], n["age_ms"], n["encoder_ticks"]) for n in live["nodes"][4:]] == [("absent", None, None)] * 2

    os.kill(sim.pid, signal.SIGSTOP)
    monitor.event("link_stale", 10)
    frozen = monitor.state(lambda s: s["link"]["snapshot_age_ms"] > 1000, 10, "a second without data")
    assert frozen["link"]["state"] == "stale"
    # The last values stay visible, but every node says how old they are: none passes for live.
    assert all(n["state"] == "stale" and n["age_ms"] > 1000 for n in frozen["nodes"][:4])
    assert frozen["nodes"][0]["encoder_ticks"] is not None
    assert monitor.proc.poll() is None  # within --give-up it waits

    os.kill(sim.pid, signal.SIGCONT)
    back = monitor.event("link_back", 10)
    assert back["after_s"] > 1.0 and back["reconnects"] == 0
    resumed = monitor.state(lambda s: all_live(s, 4), 10, "every node live again")
    assert resumed["cycle"] > frozen["cycle"]
    monitor.proc.send_signal(signal.SIGINT)  # Ctrl-C ends the view normally
    assert monitor.proc.wait(timeout=10) == 0


def test_a_killed_lead_is_lost_back_when_restarted_and_given_up_on(tmp_path, cleanup):
    link = tmp_path / "lead"
    sim = start_sim(link)
    cleanup.append(sim)
    monitor = Monitor(link, give_up=3)
    cleanup.append(monitor)
    monitor.state(lambda s: all_live(s, 6), 30, "every node live")
    # A second simulation on the same --link is refused; the first keeps its link.
    served = os.readlink(link)
    second = subprocess.run([*PANOVINE, "firmware-sim", "--link", str(link), "--duration", "1"],
                            capture_output=True, text=True, timeout=120)
    assert second.returncode == 1 and "is served by another running firmware simulation" in second.stderr
    assert os.readlink(link) == served

    sim.kill()
    sim.wait(timeout=10)
    monitor.event("link_lost", 10)
    lost = monitor.state(lambda s: s["link"]["state"] == "lost", 10, "the lost link in a state line")
    assert all(n["state"] != "live" for n in lost["nodes"])

    restarted = start_sim(link)  # the killed one's stale symlink is replaced; its claim died with it
    cleanup.append(restarted)
    back = monitor.event("link_back", 20)
    assert back["reconnects"] == 1
    monitor.state(lambda s: all_live(s, 6), 20, "every node live on the restarted lead")

    restarted.kill()
    monitor.event("link_lost", 10)
    assert monitor.proc.wait(timeout=20) == 1  # --give-up 3: it gives up, and says so
    err = monitor.proc.stderr.read().strip().splitlines()
    assert len(err) == 1 and "no data from the lead at" in err[0] and "(the port closed): giving up (--give-up 3)" in err[0]


def jog(link: Path, *argv: str) -> tuple[int, dict | None, str]:
    done = subprocess.run([*PANOVINE, "bus", "jog", "--port", str(link), "--timeout", "5", "--json", *argv],
                          capture_output=True, text=True, timeout=120)
    return done.returncode, json.loads(done.stdout) if done.returncode == 0 else None, done.stderr


def test_jog_keeps_the_motor_within_its_joints_limits(tmp_path, cleanup):
    link = tmp_path / "lead"
    cleanup.append(start_sim(link))
    # A long full-duty pulse is braked where the joint's limit is, not where the pulse would end.
    code, data, err = jog(link, "--node", "3", "--motor", "1", "--duty", "-1", "--ms", "5000")
    assert code == 0, err
    assert data["limits"] == [-47038, 47038] and data["stopped_at_limit"] <= -47038
    assert data["ticks_after"][1] > -49888 - 2000  # braked: it coasts a little, not for the rest of 5 s
    assert "note: braked at" in err and "the end of joint pair2_proximal's limits" in err
    # From there, further out is refused; back in is fine, and so is a target inside the limits.
    code, _, err = jog(link, "--node", "3", "--motor", "1", "--duty", "-0.3", "--ms", "100")
    assert code == 1 and "at or past the end of joint pair2_proximal's limits" in err
    code, data, err = jog(link, "--node", "3", "--motor", "1", "--to", "1000", "--ms", "3000")
    assert code == 0 and abs(data["ticks_after"][1] - 1000) < 300, err
