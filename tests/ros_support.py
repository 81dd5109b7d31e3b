"""What the DDS tests share: loopback only, a random domain, node processes that are always ended.

Importing this module points Cyclone DDS at a configuration that keeps every
packet on the loopback interface (before any participant of this process
exists), and the node processes inherit it. Nothing here is varipole's code.
"""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
import sys
from pathlib import Path

#: The loopback-only Cyclone DDS configuration, written out here (not taken from varipole).
LOOPBACK = (
    '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers>'
    "</Discovery></Domain></CycloneDDS>"
)
os.environ["CYCLONEDDS_URI"] = LOOPBACK
os.environ.pop("ROS_DOMAIN_ID", None)

SRC = str(Path(__file__).resolve().parents[1] / "src")
#: A node process that has not ended by then is killed, s.
PROCESS_TIMEOUT = 60


def random_domain() -> int:
    """A domain id no other test run is likely to share (1 to 232)."""
    return random.SystemRandom().randrange(1, 233)


def node_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("ROS_DOMAIN_ID", None)
    env.update(extra)
    return env


@contextlib.contextmanager
def node(*args: str, env: dict[str, str] | None = None):
    """``python -m varipole ARGS`` running in the background; killed on the way out if still running."""
    proc = subprocess.Popen([sys.executable, "-m", "varipole", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env or node_env())  # fmt: skip
    try:
        yield proc
    finally:
        if proc.returncode is None:  # not finished through finish(): end it
            proc.kill()
            proc.communicate(timeout=PROCESS_TIMEOUT)


def finish(proc: subprocess.Popen, timeout: float = PROCESS_TIMEOUT) -> tuple[int, str, str]:
    """Wait for a node process; ``(status, stdout, stderr)``."""
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err
