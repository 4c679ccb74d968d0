"""ZeroMQ CURVE keys of a client: the worker's public key and the client's own key pair.

``ClientKeys.load(server_public, client_secret)`` reads key files written by ``morphostyle keys``
(``zmq.auth`` certificate files: ``*.key`` holds a public key, ``*.key_secret`` a key pair);
``apply`` makes a socket a CURVE client of the worker (before it connects). A client without the
keys the worker allows gets no answer on either socket: the handshake fails.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth

from morphostyle.errors import ConfigError


@dataclass(frozen=True)
class ClientKeys:
    """Z85 keys (bytes): the worker's public key, the client's public and secret keys."""

    server_public: bytes
    public: bytes
    secret: bytes

    @classmethod
    def load(cls, server_public: str | Path, client_secret: str | Path) -> ClientKeys:
        """Keys from files: the worker's ``server.key`` and the client's ``<name>.key_secret``."""
        try:
            server, _ = zmq.auth.load_certificate(str(server_public))
            public, secret = zmq.auth.load_certificate(str(client_secret))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read CURVE keys: {exc}", "make them with `morphostyle keys DIR`") from None
        if secret is None:
            raise ConfigError(f"{client_secret} holds no secret key", "pass the client's .key_secret file")
        return cls(server, public, secret)

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE client of the worker (call before ``connect``)."""
        sock.curve_serverkey = self.server_public
        sock.curve_publickey = self.public
        sock.curve_secretkey = self.secret
