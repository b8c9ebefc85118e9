"""The MAVLink 2 signing key file: the 32-byte secret key as 64 hex digits (whitespace ignored).

One format for both ends, like ``tlog.py``: the vehicle (``sim_vehicle --signing-key-file``) and
the ground station (``icsrl fly --signing-key-file``, :func:`icsrl_mav.link.mavlink.connect`)
read it here. Make one with ``python -c "import secrets; print(secrets.token_hex(32))" > key.hex``
and keep it readable by its owner only (docs/security.md).
"""

from __future__ import annotations

from pathlib import Path

from icsrl_mav.errors import ConfigError

SIGNING_KEY_BYTES = 32


def read_signing_key(path: str | Path) -> bytes:
    """The key in ``path``; :class:`ConfigError` naming the file if it holds no valid key."""
    try:
        text = Path(path).read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise ConfigError(f"signing key file {str(path)!r}: {exc.strerror or exc}") from None
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError(f"signing key file {str(path)!r}: not hex digits") from None
    if len(key) != SIGNING_KEY_BYTES:
        raise ConfigError(
            f"signing key file {str(path)!r}: {len(key)} bytes, expected {SIGNING_KEY_BYTES} (64 hex digits)"
        )
    return key
