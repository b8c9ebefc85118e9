"""A real Mosquitto broker for the MQTT tests: its own config, password file and ACL.

:class:`Mosquitto` writes everything into a fresh folder (owned by the ``mosquitto`` user when
we are root, as the broker drops to it; files mode 0600): a listener on a free loopback port,
no anonymous access, a password file made with ``mosquitto_passwd``, an ACL. It starts the
broker, waits until the port answers, and stops it (:meth:`restart` keeps the port).

Users (the password is the user name reversed, see :data:`USERS`):

- ``icsrl``: read and write everything under ``icsrl/`` (the fly and bridge processes);
- ``feeder``: write ``icsrl/tracks/#`` only (a track source);
- ``observer``: read ``icsrl/#`` only.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

HOST = "127.0.0.1"
USERS = {"icsrl": "lsrci", "feeder": "redeef", "observer": "revresbo"}
ACL = """\
user icsrl
topic readwrite icsrl/#

user feeder
topic write icsrl/tracks/#

user observer
topic read icsrl/#
"""
START_WALL_S = 15.0


def mosquitto_binary() -> str | None:
    return shutil.which("mosquitto") or next(
        (p for p in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto") if os.access(p, os.X_OK)), None
    )


def _free_port() -> int:
    # Mosquitto cannot report a port the system chose, so ask for one and hand it over;
    # start() retries with another when something took it in between.
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _let_the_broker_in(folder: Path) -> None:
    """As root the broker drops to the ``mosquitto`` user, which must traverse the folders above its
    own (the run's temporary folder is pytest's, mode 0700: tests/conftest.py) to read its files:
    traverse, not list."""
    if os.geteuid() != 0:
        return
    for p in (folder, *folder.parents):
        if p == Path("/tmp") or p == Path(p.anchor):
            break
        p.chmod(p.stat().st_mode | 0o111)


class Mosquitto:
    """One broker process; ``with Mosquitto() as broker:`` starts and stops it."""

    def __init__(self, tls: bool = False) -> None:
        """``tls``: the listener speaks TLS only, with a server certificate for 127.0.0.1 signed by a
        throw-away CA (:attr:`ca_file`), made with ``openssl``."""
        binary = mosquitto_binary()
        if binary is None or shutil.which("mosquitto_passwd") is None:
            raise FileNotFoundError("mosquitto / mosquitto_passwd not installed")
        self.binary = binary
        self.dir = Path(tempfile.mkdtemp(prefix="icsrl-mosquitto-"))
        _let_the_broker_in(self.dir.parent)
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = self.dir / "mosquitto.log"
        self.tls = tls
        self.ca_file = self.dir / "ca.crt"
        self._write_files()

    def url(self, user: str = "icsrl", password: str | None = None, prefix: str = "icsrl") -> str:
        scheme = "mqtts" if self.tls else "mqtt"
        query = f"?ca={self.ca_file}" if self.tls else ""
        return f"{scheme}://{user}:{USERS[user] if password is None else password}@{HOST}:{self.port}/{prefix}{query}"

    def _make_certificates(self) -> list[Path]:
        d = self.dir
        ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
        run = lambda *args: subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=d)  # noqa: E731
        run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2", "-subj", "/CN=icsrl test CA")
        run("req", *ec, "-keyout", "server.key", "-out", "server.csr", "-subj", f"/CN={HOST}")
        (d / "san.ext").write_text(f"subjectAltName=IP:{HOST}\n")
        run(
            "x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "server.crt", "-days", "2", "-extfile", "san.ext",
        )  # fmt: skip
        return [d / "server.crt", d / "server.key", d / "ca.crt"]

    def _write_files(self) -> None:
        passwd, acl = self.dir / "passwd", self.dir / "acl"
        passwd.touch(mode=0o600)
        for user, password in USERS.items():
            subprocess.run(["mosquitto_passwd", "-b", str(passwd), user, password], check=True, capture_output=True)
        acl.write_text(ACL)
        self.conf = self.dir / "mosquitto.conf"
        acl.chmod(0o600)
        self.files = [passwd, acl]
        if self.tls:
            self.files += self._make_certificates()
            for path in self.files:
                path.chmod(0o600)
        owner = None
        if os.geteuid() == 0:
            with contextlib.suppress(KeyError):
                owner = pwd.getpwnam("mosquitto")
        for path in [self.dir, *self.files]:
            if owner is not None:
                os.chown(path, owner.pw_uid, owner.pw_gid)
        self._passwd, self._acl = passwd, acl

    def _write_conf(self) -> None:
        self.conf.write_text(
            f"per_listener_settings false\nallow_anonymous false\npassword_file {self._passwd}\n"
            f"acl_file {self._acl}\npersistence false\nlistener {self.port} {HOST}\n"
            + (
                f"cafile {self.ca_file}\ncertfile {self.dir / 'server.crt'}\nkeyfile {self.dir / 'server.key'}\n"
                if self.tls
                else ""
            )
            + f"log_dest file {self.log_path}\nlog_type error\nlog_type warning\nlog_type notice\n"
        )
        self.conf.chmod(0o600)
        if os.geteuid() == 0:
            with contextlib.suppress(KeyError):
                owner = pwd.getpwnam("mosquitto")
                os.chown(self.conf, owner.pw_uid, owner.pw_gid)
                self.log_path.touch(mode=0o600)
                os.chown(self.log_path, owner.pw_uid, owner.pw_gid)

    def start(self) -> None:
        for _ in range(5):
            self.port = self.port or _free_port()
            self._write_conf()
            self.proc = subprocess.Popen(
                [self.binary, "-c", str(self.conf)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            )
            if self._wait_listening():
                return
            self.stop()
            self.port = 0  # the port was taken meanwhile: another one
        raise RuntimeError(f"mosquitto did not start; its log: {self.log()}")

    def _wait_listening(self) -> bool:
        deadline = time.monotonic() + START_WALL_S
        while time.monotonic() < deadline:
            if self.proc is None or self.proc.poll() is not None:
                return False
            with socket.socket() as s:
                s.settimeout(0.5)
                if s.connect_ex((HOST, self.port)) == 0:
                    return True
            time.sleep(0.05)
        return False

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if proc.stderr is not None:
            proc.stderr.close()

    def restart(self) -> None:
        """Stop and start again on the same port (clients see the broker vanish and return)."""
        port = self.port
        self.stop()
        self.port = port
        self._write_conf()
        self.proc = subprocess.Popen(
            [self.binary, "-c", str(self.conf)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        if not self._wait_listening():
            raise RuntimeError(f"mosquitto did not restart on port {port}; its log: {self.log()}")

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> Mosquitto:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)
