"""Who may talk to the worker: ZeroMQ CURVE keys, a ZAP allow-list, secret PUB topics, safe binds.

``make_keys(folder)`` writes a server key pair and client key pairs (``zmq.auth`` certificate files;
``morphostyle keys``) and copies the clients' public keys into ``folder/allowed``, the allow-list a
worker is given. ``ServerAuth`` runs a ``zmq.auth.thread.ThreadAuthenticator`` (the ZAP handler)
that admits only CURVE clients whose public key is in the allow-list, and makes the worker's
ROUTER and PUB sockets CURVE servers. With CURVE the PUB socket is an ``XPUB`` in manual mode:
``SubscriptionGate`` honours a subscription only when it is exactly the secret topic of an open
stream (``stream_opened.pub_topic``, 128 random bits), so even an admitted client sees only the
streams whose topic it was given; a subscription to everything (``b""``) or to a stream id gets
nothing. ``check_bind`` refuses an endpoint reachable from other machines unless CURVE is on or the
operator said ``insecure`` (then it warns on stderr).
"""

from __future__ import annotations

import ipaddress
import secrets
import shutil
import sys
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from morphostyle.errors import ConfigError

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1", "[::1]")


def make_keys(folder: str | Path, clients: tuple[str, ...] = ("client",)) -> dict[str, Path]:
    """Write ``server.key(_secret)`` and ``<client>.key(_secret)`` into ``folder`` and the clients' public
    keys into ``folder/allowed``; returns the paths by name (``server``, ``<client>``, ``allowed``)."""
    root = Path(folder)
    allowed = root / "allowed"
    allowed.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {"allowed": allowed}
    _, secret = zmq.auth.create_certificates(str(root), "server")
    out["server"] = Path(secret)
    for name in clients:
        public, secret = zmq.auth.create_certificates(str(root), name)
        shutil.copy(public, allowed / Path(public).name)
        out[name] = Path(secret)
    return out


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` can only be reached from this machine (loopback tcp, ipc, inproc)."""
    if not endpoint.startswith("tcp://"):
        return True
    host = endpoint[len("tcp://"):].rsplit(":", 1)[0]
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # "*", an interface name or a host name


def check_bind(endpoints: list[str], curve: bool, insecure: bool) -> None:
    """Refuse a non-loopback bind without CURVE (unless ``insecure``, which warns)."""
    exposed = [e for e in endpoints if not is_loopback(e)]
    if not exposed or curve:
        return
    if not insecure:
        raise ConfigError(f"refusing to bind {', '.join(exposed)} without authentication: anyone who can reach it "
                          "could open streams and read every stream's frames",
                          "make keys with `morphostyle keys DIR` and pass --curve-secret DIR/server.key_secret "
                          "--curve-allow DIR/allowed, or bind tcp://127.0.0.1, or say --insecure")
    print(f"WARNING: binding {', '.join(exposed)} without CURVE (--insecure): any peer that can reach it may use "
          "the worker and subscribe to every stream", file=sys.stderr, flush=True)


class ServerAuth:
    """The ZAP handler and the worker's CURVE server keys (see the module docstring)."""

    def __init__(self, ctx: zmq.Context, secret_file: str | Path, allow: str | Path | None) -> None:
        try:
            self.public, self.secret = zmq.auth.load_certificate(str(secret_file))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read the server key {secret_file}: {exc}",
                              "make keys with `morphostyle keys DIR`") from None
        if self.secret is None:
            raise ConfigError(f"{secret_file} holds no secret key", "pass the server's .key_secret file")
        if allow is not None and not Path(allow).is_dir():
            raise ConfigError(f"the allow-list {allow} is not a folder", "pass DIR/allowed from `morphostyle keys`")
        self.auth = ThreadAuthenticator(ctx)
        self.auth.start()
        self.auth.configure_curve(domain="*", location=str(allow) if allow is not None else zmq.auth.CURVE_ALLOW_ANY)

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE server (before it binds)."""
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_server = True

    def stop(self) -> None:
        self.auth.stop()


def new_topic() -> bytes:
    """A stream's secret PUB topic frame: 32 hex digits (128 random bits) and a NUL."""
    return secrets.token_hex(16).encode() + b"\x00"


class SubscriptionGate:
    """Honours an XPUB subscription only when it is exactly a current secret topic."""

    def __init__(self, xpub: zmq.Socket) -> None:
        self.xpub = xpub
        self.topics: set[bytes] = set()
        self.refused = 0

    def drain(self) -> None:
        while True:
            try:
                msg = self.xpub.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            if not msg:
                continue
            topic = msg[1:]
            if msg[0] == 1 and topic in self.topics:
                self.xpub.setsockopt(zmq.SUBSCRIBE, topic)
            elif msg[0] == 0:
                self.xpub.setsockopt(zmq.UNSUBSCRIBE, topic)
            else:
                self.refused += 1
