"""Print the project's runtime requirements from pyproject.toml, one per line, for ``pip install -r``.

``python requirements.py PYPROJECT`` prints them all; ``python requirements.py PYPROJECT numpy pymavlink``
only the named ones (with the pins pyproject gives them). The images install their dependencies from
this list before the source is copied in, so a source change does not reinstall torch.
"""

from __future__ import annotations

import re
import sys
import tomllib


def requirement_name(requirement: str) -> str:
    """``"torch==2.13.0"`` -> ``"torch"`` (normalised: lower case, ``_`` as ``-``)."""
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python requirements.py PYPROJECT [NAME ...]", file=sys.stderr)
        return 2
    with open(argv[0], "rb") as f:
        requirements = tomllib.load(f)["project"]["dependencies"]
    wanted = {requirement_name(name) for name in argv[1:]}
    unknown = wanted - {requirement_name(r) for r in requirements}
    if unknown:
        print(f"requirements.py: {', '.join(sorted(unknown))} not in {argv[0]}'s dependencies", file=sys.stderr)
        return 2
    for requirement in requirements:
        if not wanted or requirement_name(requirement) in wanted:
            print(requirement)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
