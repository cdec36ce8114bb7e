"""A real ``tandem serve`` for the tests: started with a unique service name, waited for,
killed at the end. The binary comes from $TANDEM_BIN (the Rust wrapper sets it to the build
under test), else ``tandem`` on PATH."""

import json
import os
import shutil
import signal
import subprocess
import tempfile
import time

from tandem_client import Client, NoService

# A debug build prepares the built-in map for the sweep in tens of seconds on a busy machine.
READY_TIMEOUT_S = 600


def tandem_binary():
    """The daemon binary under test."""
    binary = os.environ.get("TANDEM_BIN") or shutil.which("tandem")
    if not binary:
        raise RuntimeError("set TANDEM_BIN to the tandem binary (or put `tandem` on PATH)")
    return binary


def unique_name(tag):
    """A service name no other test run uses (cargo runs test binaries in parallel)."""
    return f"py-{tag}-{os.getpid()}-{time.time_ns()}"


def sample_cases(n=5, seed=1):
    """Deviations on the built-in map (``tandem cases``): free starts, free human paths."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "cases.json")
        subprocess.run(
            [tandem_binary(), "cases", "--n", str(n), "--seed", str(seed), "--out", out],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        with open(out, encoding="utf-8") as f:
            doc = json.load(f)
    return [(c["theta0"], [tuple(p) for p in c["human_path"]]) for c in doc["cases"]]


class Daemon:
    """``tandem serve --service NAME`` on the built-in map, as a child process."""

    def __init__(self, tag):
        self.name = unique_name(tag)
        self._log = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            [tandem_binary(), "serve", "--service", self.name],
            stdout=self._log, stderr=subprocess.STDOUT,
        )

    def wait_ready(self):
        """Blocks until the service exists and beats (the map is prepared first)."""
        give_up = time.monotonic() + READY_TIMEOUT_S
        while True:
            if self.process.poll() is not None:
                code = self.process.returncode
                raise RuntimeError(f"tandem serve exited with {code}:\n{self.log()}")
            try:
                with Client(self.name) as probe:
                    while time.monotonic() < give_up and self.process.poll() is None:
                        if probe.planner_alive():
                            return
                        time.sleep(0.05)
            except NoService:
                pass
            if time.monotonic() > give_up:
                raise RuntimeError(f"tandem serve {self.name} never came up:\n{self.log()}")
            time.sleep(0.2)

    def log(self):
        """What the daemon printed (its last lines)."""
        self._log.seek(0)
        return "".join(self._log.readlines()[-20:])

    def signal(self, sig):
        """Sends ``sig`` to the daemon."""
        self.process.send_signal(sig)

    def kill9(self):
        """kill -9: no goodbye, no cleanup — the crash a robot must survive."""
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def stop(self):
        """Ends the daemon however it stands (also a stopped one) and closes its log."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self._log.close()
