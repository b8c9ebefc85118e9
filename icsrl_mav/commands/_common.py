"""Helpers shared by the command modules.

The argument validators are argparse ``type=`` functions: a bad value ends the command before
any work with argparse's one-line error (``error: argument --seed: ...``) and exit code 2. Those
that know no command (numbers, files, the key file) live in :mod:`icsrl_mav.validate`, which
``sim_vehicle``'s command line uses too, and are re-exported here.
"""

from __future__ import annotations

import argparse
import dataclasses
import ipaddress
import json
import math
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from icsrl_mav.errors import ConfigError, IcsrlError

# The validators that know no command live in icsrl_mav.validate (sim_vehicle's command line uses them too).
from icsrl_mav.validate import finite_float as finite_float
from icsrl_mav.validate import float_in as float_in
from icsrl_mav.validate import input_file as input_file
from icsrl_mav.validate import int_in as int_in
from icsrl_mav.validate import nonnegative_int as nonnegative_int
from icsrl_mav.validate import output_dir as output_dir
from icsrl_mav.validate import output_file as output_file
from icsrl_mav.validate import positive_float as positive_float
from icsrl_mav.validate import positive_int as positive_int
from icsrl_mav.validate import signing_key_file as signing_key_file


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path`` (creating folders) and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {path}")


@contextmanager
def raised_as(kind: type[IcsrlError], meaning: type[IcsrlError]) -> Iterator[None]:
    """A ``kind`` error raised in the block is raised again as ``meaning``, same message: what it
    means at this point of the command, and so its exit code (``cli.EXIT_CODES``)."""
    try:
        yield
    except kind as exc:
        raise meaning(str(exc)) from exc


def default(cls: type, name: str) -> Any:
    """The default of dataclass field ``name`` of ``cls`` (so CLI defaults are never copied)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    raise KeyError(f"{cls.__name__} has no field {name!r} with a default")


def plural(n: int | None, word: str, words: str | None = None) -> str:
    """``1 exposure``, ``3 exposures``, ``0 exposures``; ``exposures unknown`` for None."""
    many = words or f"{word}s"
    if n is None:
        return f"{many} unknown"
    return f"{n} {word if n == 1 else many}"


def outcome_text(outcome: str | None) -> str:
    """``outcome: success``; ``outcome: none (no end reached)`` where the scenario did not end."""
    return f"outcome: {outcome}" if outcome is not None else "outcome: none (no end reached)"


def check_writable(path: Path | None, flag: str) -> None:
    """:func:`output_file` after parsing, for a command whose bad values return exit code 2 instead of
    ending in argparse (``icsrl evaluate --json``): :class:`ConfigError` naming ``flag``."""
    if path is None:
        return
    try:
        output_file(str(path))
    except argparse.ArgumentTypeError as exc:
        raise ConfigError(f"{flag} {exc}") from None


def add_gcs_arguments(parser: Any) -> None:
    """``--gcs ADDRESS`` and ``--gcs-commands`` (fly and demo): a ground station sees the mission."""
    parser.add_argument(
        "--gcs",
        type=connection(("udpout", "udpin", "tcp")),
        default=None,
        metavar="ADDRESS",
        help="also send a ground station (MAVProxy, QGroundControl) the vehicle's frames, the hostiles as "
        "ADSB_VEHICLE and each decision as NAMED_VALUE_FLOAT (ics_a, ics_w, ics_exp) with a STATUSTEXT at each "
        "expert switch and exposure; e.g. udpout:127.0.0.1:14550 for QGroundControl (docs/fly.md)",
    )
    parser.add_argument(
        "--gcs-commands",
        action="store_true",
        help="forward what the --gcs ground station sends (commands, mode changes) to the vehicle (default: dropped)",
    )


def add_method_arguments(parser: Any, default_method: str) -> None:
    """``--method NAME`` (any registered method) and ``--policy DIR`` (a learned method's checkpoint)."""
    from icsrl_mav.methods import METHODS

    parser.add_argument("--method", default=default_method, choices=list(METHODS), help="decision method")
    add_policy_argument(parser, "default: the method's shipped policy under policies/")


def add_policy_argument(parser: Any, default_text: str) -> None:
    """``--policy DIR`` (old spelling ``--checkpoint``): a learned method's policy folder, one made for
    that method (a folder made for another is refused, ``MethodSpec.unavailable``)."""
    parser.add_argument(
        "--policy",
        "--checkpoint",
        dest="policy",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"policy folder of a learned method, made for that method ({default_text})",
    )


# --- argument validators (argparse type=) -------------------------------------------------------
# The one validation layer of both command lines: each option's value is checked by its type= here
# or in icsrl_mav.validate, at parse time, before any work starts and before anything is created
# (tests/test_cli_bad_input.py).
MAX_SEED = 2**63 - 1
"""Seeds: 0..2^63 - 1 (what NumPy's SeedSequence, torch and EvaluationConfig take alike)."""


def seed(text: str) -> int:
    """A seed: an integer in 0..2^63 - 1."""
    value = nonnegative_int(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"{value} is too large for a seed (at most 2**63 - 1)")
    return value


def number_pair(flag: str) -> Callable[[str], tuple[float, float]]:
    """``"N,E"`` -> (N, E): two finite numbers separated by a comma (the message names ``flag``)."""

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = (float(v) for v in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{flag} {text!r}: expected two numbers separated by a comma, e.g. 1500,-300"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: the numbers must be finite")
        return a, b

    parse.__name__ = "N,E"
    return parse


def latlon(flag: str) -> Callable[[str], tuple[float, float]]:
    """``"LAT,LON"`` in degrees -> (lat, lon), -90 <= LAT <= 90 and -180 <= LON <= 180."""
    pair = number_pair(flag)

    def parse(text: str) -> tuple[float, float]:
        lat, lon = pair(text)
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: need -90 <= LAT <= 90 and -180 <= LON <= 180 (degrees)")
        return lat, lon

    parse.__name__ = "LAT,LON"
    return parse


def sim_seed(text: str) -> int:
    """``sim:SEED`` -> SEED (the referee's seed of ``--threats sim:SEED``)."""
    kind, _, value = text.partition(":")
    if kind != "sim" or not value.strip().isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: expected sim:SEED (e.g. sim:3)")
    return seed(value.strip())


def sim_threats(text: str) -> str:
    """``--threats sim:SEED`` (checked, kept as given)."""
    sim_seed(text)
    return text


_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9_-]{1,63}(?<!-)")
"""One label of a host name (an underscore allowed, as container names have them)."""


def check_host(host: str) -> None:
    """A host of a connection string: a dotted IPv4 address (each number 0..255) or a DNS name of
    letters, digits, hyphens and underscores (not resolved here: no wait on a name server at parse time)."""
    if not host:
        raise argparse.ArgumentTypeError("no host")
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise argparse.ArgumentTypeError(f"host {host!r} is not an IPv4 address") from None
        return
    if len(host) > 253 or not all(_HOST_LABEL.fullmatch(label) for label in host.rstrip(".").split(".")):
        raise argparse.ArgumentTypeError(f"host {host!r} is not a host name or IPv4 address")


def connection(kinds: tuple[str, ...] | None = None) -> Callable[[str], str]:
    """A MAVLink connection string (``icsrl_mav.link.mavlink.parse_connection``: ``KIND:HOST:PORT``, a
    serial device, a .tlog), its host well formed, a .tlog an existing file; with ``kinds`` only those
    kinds. Kept as given (the commands open it as written)."""

    def parse(text: str) -> str:
        from icsrl_mav.errors import LinkError
        from icsrl_mav.link.mavlink import NETWORK_KINDS, parse_connection

        try:
            spec = parse_connection(text)
        except LinkError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if kinds is not None and spec.kind not in kinds:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {' or '.join(f'{k}:HOST:PORT' for k in kinds)}")
        if spec.kind in NETWORK_KINDS:
            try:
                check_host(spec.address)
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentTypeError(f"connection {text!r}: {exc}") from None
        elif spec.kind == "tlog":
            input_file(spec.address)
        return text

    parse.__name__ = "connection string"
    return parse


def mqtt_url(text: str) -> str:
    """An ``mqtt://`` / ``mqtts://`` broker URL (``MqttConfig.from_url``), kept as given."""
    from icsrl_mav.link.mqtt.config import MqttConfig

    try:
        MqttConfig.from_url(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text
