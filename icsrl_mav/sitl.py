"""The real autopilots' SITL builds: find them, unpack them, run them (tests, benches, containers).

Two builds are known: ArduCopter SITL (the ``arducopter`` binary, with ArduPilot's
``copter.parm`` defaults) and PX4 SITL with its SIH quadrotor (a folder holding ``bin/px4`` and
``etc/``). Where each comes from, first match wins:

1. ``ICSRL_ARDUCOPTER_SITL`` (the binary; ``copter.parm`` beside it or named by
   ``ICSRL_ARDUCOPTER_DEFAULTS``) and ``ICSRL_PX4_SITL`` (the folder): a user's own build;
2. a bundle, ``arducopter-sitl.tar.xz`` / ``px4-sitl-sih.tar.xz`` in the folder named by
   ``ICSRL_SITL_BUNDLES`` (checked against the ``SHA256SUMS`` beside them where there is one),
   unpacked once into ``~/.cache/icsrl-mav/sitl/<hash>/`` (``ICSRL_SITL_CACHE`` moves it).

:func:`find_arducopter` and :func:`find_px4` return a :class:`Build` or a :class:`Missing` that
says what was looked for, for a test's skip reason. :class:`ArduCopterSitl` and :class:`Px4Sih`
own one running instance each (a scratch folder, a free instance number, the process, its
output) as context managers; ArduPilot SITL exits when its parent does, so the object that
starts it must live as long as the flight.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ARDUCOPTER_BUNDLE = "arducopter-sitl.tar.xz"
PX4_BUNDLE = "px4-sitl-sih.tar.xz"
CANBERRA_HOME = "-35.363261,149.165230,584,353"
"""ArduPilot's usual SITL home (lat, lon, alt m, heading deg): CMAC, Canberra."""
STOP_GRACE_S = 10.0


@dataclass(frozen=True)
class Build:
    """A SITL build ready to run: ``path`` is the ArduCopter binary or the PX4 folder."""

    path: Path
    source: str
    """Where it came from (the variable, or the bundle), for messages."""
    defaults: Path | None = None
    """ArduCopter's defaults file (``copter.parm``); None for PX4."""


@dataclass(frozen=True)
class Missing:
    """No build: ``reason`` says what was looked for (a test's skip reason)."""

    reason: str


def cache_folder() -> Path:
    return Path(os.environ.get("ICSRL_SITL_CACHE", Path.home() / ".cache" / "icsrl-mav" / "sitl"))


def bundle_folder() -> Path | None:
    """``ICSRL_SITL_BUNDLES`` if set and a folder, else None."""
    named = os.environ.get("ICSRL_SITL_BUNDLES")
    return Path(named) if named and Path(named).is_dir() else None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def unpack(bundle: Path, cache: Path | None = None) -> Path:
    """Unpack ``bundle`` into ``cache/<first 12 hex digits of its hash>/`` once; returns that folder.

    The hash is checked against ``SHA256SUMS`` beside the bundle where it names it. The archive
    is unpacked into a temporary folder first and renamed into place, so an interrupted unpack
    never leaves a half folder that looks ready.
    """
    digest = _sha256(bundle)
    sums = bundle.parent / "SHA256SUMS"
    if sums.is_file():
        for line in sums.read_text().splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[1].lstrip("*") == bundle.name and parts[0] != digest:
                raise ValueError(f"{bundle}: SHA-256 {digest} is not the {parts[0]} that {sums} names")
    target = (cache or cache_folder()) / digest[:12]
    if target.is_dir():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".unpack-", dir=target.parent))
    try:
        with tarfile.open(bundle) as tar:
            tar.extractall(scratch, filter="data")
        try:
            scratch.rename(target)
        except OSError:  # another process unpacked it meanwhile
            if not target.is_dir():
                raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return target


def _from_bundle(name: str, inner: str) -> Path | Missing:
    folder = bundle_folder()
    if folder is None:
        return Missing("ICSRL_SITL_BUNDLES does not name a folder")
    bundle = folder / name
    if not bundle.is_file():
        return Missing(f"no {name} in {folder}")
    return unpack(bundle) / inner


def find_arducopter() -> Build | Missing:
    named = os.environ.get("ICSRL_ARDUCOPTER_SITL")
    if named:
        binary = Path(named)
        if not (binary.is_file() and os.access(binary, os.X_OK)):
            return Missing(f"ICSRL_ARDUCOPTER_SITL={named} is not an executable file")
        defaults = Path(os.environ.get("ICSRL_ARDUCOPTER_DEFAULTS", binary.parent / "copter.parm"))
        if not defaults.is_file():
            return Missing(f"no ArduCopter defaults: {defaults} (name it with ICSRL_ARDUCOPTER_DEFAULTS)")
        return Build(binary, "ICSRL_ARDUCOPTER_SITL", defaults)
    folder = _from_bundle(ARDUCOPTER_BUNDLE, "arducopter-sitl")
    if isinstance(folder, Missing):
        return Missing(f"no ArduCopter SITL: ICSRL_ARDUCOPTER_SITL is not set and {folder.reason}")
    return Build(folder / "arducopter", ARDUCOPTER_BUNDLE, folder / "copter.parm")


def find_px4() -> Build | Missing:
    named = os.environ.get("ICSRL_PX4_SITL")
    if named:
        folder = Path(named)
        if not ((folder / "bin" / "px4").is_file() and (folder / "etc").is_dir()):
            return Missing(f"ICSRL_PX4_SITL={named} does not hold bin/px4 and etc/")
        return Build(folder, "ICSRL_PX4_SITL")
    folder = _from_bundle(PX4_BUNDLE, "px4-sitl")
    if isinstance(folder, Missing):
        return Missing(f"no PX4 SITL: ICSRL_PX4_SITL is not set and {folder.reason}")
    if shutil.which("bc") is None:
        return Missing("PX4's start-up script needs Debian's bc for PX4_SIM_SPEED_FACTOR (apt-get install bc)")
    return Build(folder, PX4_BUNDLE)


_instances_lock = threading.Lock()
_instances_taken: set[tuple[str, int]] = set()


class _Instance:
    """One running SITL process in its own scratch folder; subclasses say how to start it."""

    kind = ""
    MAX_INSTANCES = 20

    def __init__(self, build: Build, *, speedup: float, run_dir: Path | None = None) -> None:
        self.build, self.speedup = build, speedup
        self._own_dir = run_dir is None
        self.run_dir = Path(tempfile.mkdtemp(prefix=f"icsrl-{self.kind}-")) if run_dir is None else run_dir
        self.instance = -1
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = self.run_dir / f"{self.kind}.log"

    def _take_instance(self) -> int:
        with _instances_lock:
            for n in range(self.MAX_INSTANCES):
                if (self.kind, n) not in _instances_taken and self._instance_free(n):
                    _instances_taken.add((self.kind, n))
                    return n
        raise RuntimeError(f"no free {self.kind} SITL instance among 0..{self.MAX_INSTANCES - 1}")

    def _instance_free(self, n: int) -> bool:
        return True

    def argv(self) -> list[str]:
        raise NotImplementedError

    def env(self) -> dict[str, str]:
        return dict(os.environ)

    @property
    def address(self) -> str:
        raise NotImplementedError

    def output(self) -> str:
        """What the autopilot printed so far (for a failing test's message)."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> _Instance:
        self.instance = self._take_instance()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                self.argv(),
                cwd=self.run_dir,
                env=self.env(),
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            self._wait_for(self.READY_TEXT, self.READY_TIMEOUT_S)
        except BaseException:
            self.__exit__()
            raise
        return self

    READY_TEXT = ""
    READY_TIMEOUT_S = 30.0

    def _wait_for(self, text: str, timeout_s: float) -> None:
        """Until the autopilot prints ``text``: RuntimeError with its output if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"{self.kind} exited with {self.proc.returncode}:\n{self.output()[-2000:]}")
            time.sleep(0.1)
        raise RuntimeError(f"{self.kind}: no {text!r} within {timeout_s:.0f} s:\n{self.output()[-2000:]}")

    def __exit__(self, *exc: object) -> None:
        proc = self.proc
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        with _instances_lock:
            _instances_taken.discard((self.kind, self.instance))
        if self._own_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)


class ArduCopterSitl(_Instance):
    """``arducopter --model + --speedup K -I N`` in a scratch folder; MAVLink on TCP 5760 + 10 N.

    The simulation starts when the first client connects; the EKF has its origin after about
    40 s of simulated time (``icsrl fly`` waits for it). Entering returns once the port listens.
    """

    kind = "arducopter"
    READY_TEXT = "Waiting for connection"
    """Printed once its MAVLink TCP port listens."""

    def __init__(self, build: Build, *, speedup: float = 5.0, home: str = CANBERRA_HOME, **kw: object) -> None:
        super().__init__(build, speedup=speedup, **kw)  # type: ignore[arg-type]
        self.home = home

    def _instance_free(self, n: int) -> bool:
        import socket

        with socket.socket() as s:  # its port still held ~2.5 s after the last one stopped
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", 5760 + 10 * n))
            except OSError:
                return False
        return True

    def argv(self) -> list[str]:
        return [
            str(self.build.path),
            "--model",
            "+",
            "--speedup",
            f"{self.speedup:g}",
            "--defaults",
            str(self.build.defaults),
            f"-I{self.instance}",
            "--home",
            self.home,
        ]

    @property
    def address(self) -> str:
        return f"tcp:127.0.0.1:{5760 + 10 * self.instance}"


class Px4Sih(_Instance):
    """PX4 SITL with the SIH quadrotor (airframe 10040) as instance N: its offboard link sends to
    ``127.0.0.1:14540 + N`` (connect with ``udpin:``). ``params`` are set at start-up (PX4's
    ``PX4_PARAM_<NAME>`` variables); the logger is off unless ``params`` say otherwise. Entering
    returns once PX4 is ready for take-off."""

    kind = "px4"
    READY_TEXT = "Ready for takeoff"
    """Printed about 5 s after start, once the estimator has settled."""
    READY_TIMEOUT_S = 60.0

    def __init__(
        self,
        build: Build,
        *,
        speedup: float = 5.0,
        params: dict[str, str] | None = None,
        log_topics: dict[str, int] | None = None,
        **kw: object,
    ) -> None:
        super().__init__(build, speedup=speedup, **kw)  # type: ignore[arg-type]
        logging = {"SDLOG_MODE": "-1"} if log_topics is None else {"SDLOG_MODE": "0"}  # 0: armed to disarmed
        self.params = {**logging, **(params or {})}
        self.log_topics = log_topics
        """With topics (name -> interval in ms), PX4's logger writes only those (its
        ``etc/logging/logger_topics.txt``) to ``log/*/*.ulg`` while armed: a small ULog."""

    def _private_etc(self) -> None:
        """The run folder's own ``etc-private``: links to the build's ``etc``, but for ``logging/logger_topics.txt``
        (PX4 reads the topic list there and would otherwise take the build's shared folder)."""
        etc = self.run_dir / "etc-private"  # PX4 links the run folder's etc to the folder it is given
        etc.mkdir(parents=True, exist_ok=True)
        source = self.build.path / "etc"
        for entry in source.iterdir():
            if entry.name != "logging" and not (etc / entry.name).exists():
                (etc / entry.name).symlink_to(entry)
        logging = etc / "logging"
        logging.mkdir(exist_ok=True)
        if (source / "logging").is_dir():
            for entry in (source / "logging").iterdir():
                if not (logging / entry.name).exists():
                    (logging / entry.name).symlink_to(entry)
        topics = "".join(f"{name} {interval_ms}\n" for name, interval_ms in (self.log_topics or {}).items())
        (logging / "logger_topics.txt").write_text(topics)

    def __enter__(self) -> Px4Sih:
        if self.log_topics is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._private_etc()
        super().__enter__()
        return self

    def argv(self) -> list[str]:
        if self.log_topics is not None:  # the run folder's own etc (_private_etc)
            etc = self.run_dir / "etc-private"
            return [str(self.build.path / "bin" / "px4"), "-d", str(etc), "-i", str(self.instance)]
        return [str(self.build.path / "bin" / "px4"), "-d", str(self.build.path / "etc"), "-i", str(self.instance)]

    def logs(self) -> list[Path]:
        """The ULogs PX4 wrote, oldest first."""
        return sorted((self.run_dir / "log").rglob("*.ulg"))

    def _instance_free(self, n: int) -> bool:
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", 14540 + n))  # where its offboard link will send
            except OSError:
                return False
        return True

    def env(self) -> dict[str, str]:
        env = super().env()
        env["PX4_SIM_MODEL"] = "sihsim_quadx"
        env["PX4_SIM_SPEED_FACTOR"] = f"{self.speedup:g}"
        env.update({f"PX4_PARAM_{k}": v for k, v in self.params.items()})
        return env

    @property
    def address(self) -> str:
        return f"udpin:127.0.0.1:{14540 + self.instance}"
