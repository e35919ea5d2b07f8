"""Start and stop real SITL builds for the opt-in ``make test-sitl`` suite (docs/sitl.md).

Each simulator runs in its own process group (``start_new_session``) started here, in a fresh
working directory, as the unprivileged user :data:`SITL_USER` when the suite runs as root (so
PX4 cannot give its threads SCHED_FIFO priority; ``ulimit -r 0`` as well); it is stopped by
that group's id (SIGTERM, then SIGKILL after a timeout). Ports are loopback only: PX4's are
fixed per instance (its ROMFS: the onboard/API link sends to 127.0.0.1:14540+N), ArduCopter's
SERIAL0 is a UDP client to a free port chosen here.

Nothing here builds anything: the builds are the user's (``PX4_SITL_DIR``, ``ARDUPILOT_SITL``,
``ARDUPILOT_DEFAULTS``).
"""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from mavcommon.held_ports import HeldUdpPort

#: The unprivileged user the simulators run as when the suite runs as root.
SITL_USER = "sitl"
#: Seconds a stopped simulator gets between SIGTERM and SIGKILL.
STOP_TIMEOUT_S = 10.0
#: PX4's API (onboard) link: it sends to 127.0.0.1:(this + instance).
PX4_API_PORT = 14540


@dataclass
class Sitl:
    """A running simulator: its process (the group leader), working dir, log, and the URL the
    station connects with (``udpin:127.0.0.1:PORT``)."""

    proc: subprocess.Popen
    workdir: Path
    log: Path
    connect: str
    port: int
    #: the holder of ``port`` while the simulator runs (None: a fixed port it binds itself)
    held: HeldUdpPort | None = None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        """SIGTERM to its process group, SIGKILL after :data:`STOP_TIMEOUT_S`; removes the
        working directory (the log is kept next to it)."""
        if self.proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(timeout=STOP_TIMEOUT_S)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self.held is not None:
            self.held.close()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def udp_port_free(port: int) -> bool:
    """True when 127.0.0.1:``port`` (UDP) can be bound now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _user_prefix() -> tuple[list[str], int | None, int | None]:
    """(command prefix, uid, gid): ``runuser -u sitl --`` when root (the user created with
    ``useradd -m`` if missing), else nothing."""
    if os.geteuid() != 0:
        return [], None, None
    try:
        pw = pwd.getpwnam(SITL_USER)
    except KeyError:
        subprocess.run(["useradd", "-m", SITL_USER], check=True, timeout=30)
        pw = pwd.getpwnam(SITL_USER)
    return ["runuser", "-u", SITL_USER, "--"], pw.pw_uid, pw.pw_gid


def _workdir(tag: str, uid: int | None, gid: int | None) -> Path:
    """A fresh directory under the system temp dir, owned by the simulator's user."""
    d = Path(tempfile.mkdtemp(prefix=f"gcs-sitl-{tag}-"))
    if uid is not None:
        os.chown(d, uid, gid if gid is not None else -1)
    d.chmod(0o755)
    return d


def _spawn(cmd: list[str], workdir: Path, log: Path, env: dict[str, str]) -> subprocess.Popen:
    fh = open(log, "wb")  # noqa: SIM115  (the child owns it; closed here after the fork)
    try:
        return subprocess.Popen(cmd, cwd=workdir, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    finally:
        fh.close()


def start_px4(build: Path, instance: int, log_dir: Path,
              home: tuple[float, float, float] | None = None) -> Sitl:
    """PX4 SITL (SIH quadx, ``bin/px4 -d -i N -w WORKDIR etc``) instance ``instance`` with its
    home (lat deg, lon deg, alt m AMSL) or PX4's default; the station's URL is
    ``udpin:127.0.0.1:14540+N``. Raises RuntimeError if that port is taken."""
    port = PX4_API_PORT + instance
    if not udp_port_free(port):
        raise RuntimeError(f"UDP 127.0.0.1:{port} is taken: PX4 instance {instance} sends there")
    prefix, uid, gid = _user_prefix()
    wd = _workdir(f"px4-{instance}", uid, gid)
    envs = ["PX4_SIM_MODEL=sihsim_quadx"]
    if home is not None:
        envs += [f"PX4_HOME_LAT={home[0]:.7f}", f"PX4_HOME_LON={home[1]:.7f}",
                 f"PX4_HOME_ALT={home[2]:.1f}"]
    cmd = [*prefix, "bash", "-c", 'ulimit -r 0 2>/dev/null; exec env "$@"', "_", *envs,
           str(build / "bin" / "px4"), "-d", "-i", str(instance), "-w", str(wd),
           str(build / "etc")]
    log = log_dir / f"px4-{instance}.log"
    return Sitl(_spawn(cmd, wd, log, dict(os.environ)), wd, log,
                f"udpin:127.0.0.1:{port}", port)


def start_arducopter(binary: Path, defaults: Path, log_dir: Path,
                     home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)) -> Sitl:
    """ArduCopter SITL (``--model quad --speedup 1 -w``, fresh EEPROM) with SERIAL0 a UDP
    client to a free loopback port (the station listens there: ``udpin:127.0.0.1:PORT``),
    SERIAL1/2 off. Its parent is a shell of the same user that waits for it (ArduPilot SITL
    exits when it cannot signal its parent)."""
    held = HeldUdpPort()  # held while it runs: the station's udpin binds beside the holder
    held.park()
    port = held.port
    prefix, uid, gid = _user_prefix()
    wd = _workdir("arducopter", uid, gid)
    cmd = [*prefix, "bash", "-c",
           'ulimit -r 0 2>/dev/null; "$@" & c=$!; trap "kill $c" TERM; wait $c', "_",
           str(binary), "--model", "quad", "--speedup", "1", "-w", "--defaults", str(defaults),
           "-I0", "--home", f"{home[0]},{home[1]},{home[2]},0",
           "--serial0", f"udpclient:127.0.0.1:{port}", "--serial1", "none", "--serial2", "none"]
    log = log_dir / "arducopter.log"
    try:
        proc = _spawn(cmd, wd, log, dict(os.environ))
    except BaseException:
        held.close()
        raise
    return Sitl(proc, wd, log, f"udpin:127.0.0.1:{port}", port, held)


def wait_log(sitl: Sitl, needle: str, timeout_s: float) -> float:
    """Seconds until ``needle`` appears in the simulator's log; RuntimeError on timeout or if
    it exits first (the log's tail in the message)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if needle in sitl.log_text():
            return time.monotonic() - t0
        if not sitl.alive():
            raise RuntimeError(f"SITL exited ({sitl.proc.returncode}): {sitl.log_text()[-800:]}")
        time.sleep(0.2)
    raise RuntimeError(f"no {needle!r} in the SITL log after {timeout_s:.0f} s: "
                       f"{sitl.log_text()[-800:]}")
