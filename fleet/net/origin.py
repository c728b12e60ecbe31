"""Origin tags: defence in depth beside the access control.

The world tags what it sends to agent i with agent i's origin key and what it sends the
supervisor with the supervisor's; agent i tags its commands with its own, the supervisor its
acks. A receiver drops (and counts) a message whose tag is not right, so even through a hub
without the access control (a router of one's own) a role cannot forge the world's states or
positions, or another agent's commands. The world holds the root key; every other key is
derived from it and the role's name (HMAC-SHA256). A tag is keyed BLAKE2b (RFC 7693, a MAC in
its keyed mode) of 16 bytes: unlike ``hmac.digest`` it does not release the GIL on a short
message, which in a process with busy threads costs a wait for the GIL on every message
(measured: 2 µs alone, 68 µs beside one busy thread).
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from fleet.net.identity import SUPERVISOR, WORLD, agent_role

if TYPE_CHECKING:
    from fleet.net.identity import Credentials

TAG_BYTES = 16
#: hashlib releases the GIL while it hashes this many bytes or more at once; fed in smaller
#: pieces, a tag never waits to take the GIL back
_GIL_FREE_CHUNK = 2047
_PERSON = b"fleet origin"


def derive_origin(root: bytes, role: str) -> bytes:
    """A role's origin key, from the world's root key."""
    return hmac.digest(root, b"fleet origin key\x00" + role.encode(), "sha256")


def _mac(key: bytes, key_expr: str, payload: bytes) -> bytes:
    h = hashlib.blake2b(key_expr.encode() + b"\x00", key=key, digest_size=TAG_BYTES, person=_PERSON)
    if len(payload) <= _GIL_FREE_CHUNK:
        h.update(payload)
    else:
        view = memoryview(payload)
        for i in range(0, len(view), _GIL_FREE_CHUNK):
            h.update(view[i : i + _GIL_FREE_CHUNK])
    return h.digest()


class Origin:
    """Origin tags: keyed BLAKE2b of :data:`TAG_BYTES` over (key expr, NUL, payload) with the
    role's origin key, carried as the message's Zenoh attachment. ``keys``: role -> origin key,
    the roles this process tags for or checks from."""

    __slots__ = ("_keys",)

    def __init__(self, keys: Mapping[str, bytes]) -> None:
        self._keys = dict(keys)

    @classmethod
    def of(cls, creds: Credentials, ids: Iterable[int] = ()) -> Origin | None:
        """The world: every agent's and the supervisor's key, from its root; any other role:
        its own. None for a role with no origin key (router, launcher)."""
        if creds.origin is None:
            return None
        if creds.role == WORLD:
            roles = [SUPERVISOR, *(agent_role(i) for i in ids)]
            return cls({r: derive_origin(creds.origin, r) for r in roles})
        return cls({creds.role: creds.origin})

    def tag(self, role: str, key_expr: str, payload: bytes) -> bytes:
        return _mac(self._keys[role], key_expr, payload)

    def valid(self, role: str, key_expr: str, payload: bytes, tag: bytes | None) -> bool:
        k = self._keys.get(role)
        if k is None or tag is None or len(tag) != TAG_BYTES:
            return False
        return hmac.compare_digest(_mac(k, key_expr, payload), tag)
