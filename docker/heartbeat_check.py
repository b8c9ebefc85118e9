"""Container health check: the vehicle's TCP port accepts a client and a first HEARTBEAT arrives.

``python heartbeat_check.py [HOST:PORT] [--timeout S]`` exits 0 once a MAVLink HEARTBEAT is read from
``HOST:PORT`` (default ``127.0.0.1:5760``), 1 with the reason otherwise (port closed, no heartbeat in
``S`` wall seconds, default 5). It sends nothing, so it never disturbs a lockstep vehicle: sim_vehicle
sends each new TCP client one HEARTBEAT at once, and one per wall second while no steps arrive.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink


def wait_for_heartbeat(host: str, port: int, timeout_s: float) -> str | None:
    """None once a HEARTBEAT arrived, else why not."""
    deadline = time.monotonic() + timeout_s
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as e:
        return f"tcp:{host}:{port} refused the connection ({e})"
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    with sock:
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            try:
                data = sock.recv(4096)
            except TimeoutError:
                break
            except OSError as e:
                return f"tcp:{host}:{port} failed while reading ({e})"
            if not data:
                return f"tcp:{host}:{port} closed the connection before a HEARTBEAT"
            messages = parser.parse_buffer(data) or []
            if any(m.get_type() == "HEARTBEAT" for m in messages):
                return None
    return f"no HEARTBEAT from tcp:{host}:{port} in {timeout_s:g} s"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("address", nargs="?", default="127.0.0.1:5760", metavar="HOST:PORT")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="wall seconds to wait (default 5)")
    args = p.parse_args(argv)
    host, sep, port = args.address.rpartition(":")
    if not sep or not port.isdigit():
        p.error(f"address {args.address!r} is not HOST:PORT")
    reason = wait_for_heartbeat(host or "127.0.0.1", int(port), args.timeout)
    if reason is not None:
        print(f"heartbeat_check: {reason}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
