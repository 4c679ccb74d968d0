"""Protocol version of the MorphoStyle wire protocol (``protocol/SPEC.md``, section "Versioning").

The version is ``MAJOR.MINOR``. A minor bump only adds (optional fields, new message types, new
error codes); a major bump changes or removes something. A receiver accepts any message whose major
equals its own and whose minor is at most its own (``hello`` is accepted at any minor of the same
major, so that the two peers can negotiate the lower minor in ``welcome``); anything else is answered
with a ``bad_version`` error, whose layout never changes.
"""

from __future__ import annotations

import re

PROTOCOL_VERSION = "1.2"  # keep in step with the version line of SPEC.md (tests/test_protocol_spec.py)

_VERSION_RE = re.compile(r"^(0|[1-9][0-9]{0,2})\.(0|[1-9][0-9]{0,2})$")


def parse_version(text: str) -> tuple[int, int] | None:
    """``"1.0" -> (1, 0)``; None for anything that is not ``MAJOR.MINOR`` with 1-3 digit numbers."""
    if not isinstance(text, str):
        return None
    m = _VERSION_RE.match(text)
    return (int(m.group(1)), int(m.group(2))) if m else None


PROTOCOL_MAJOR, PROTOCOL_MINOR = parse_version(PROTOCOL_VERSION)  # type: ignore[misc]


def accepts(version: tuple[int, int], *, negotiating: bool = False) -> bool:
    """Whether a message sent at ``version`` is decodable here (``negotiating``: it is a ``hello``)."""
    major, minor = version
    return major == PROTOCOL_MAJOR and (negotiating or minor <= PROTOCOL_MINOR)


def negotiate(peer: tuple[int, int]) -> str:
    """The version both peers speak after ``hello``: same major, the lower minor."""
    if peer[0] != PROTOCOL_MAJOR:
        raise ValueError(f"protocol major {peer[0]} is not ours ({PROTOCOL_MAJOR})")
    return f"{PROTOCOL_MAJOR}.{min(peer[1], PROTOCOL_MINOR)}"
