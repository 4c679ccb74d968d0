"""Authentication over real sockets: a worker refuses to bind every interface without CURVE (or
--insecure, which warns); with CURVE keys (``morphostyle keys``) an allowed client is served and its
stream's frames come on the PUB socket under the stream's secret topic only, while a client or
subscriber without an allowed key gets nothing on either socket, and an allowed subscriber that
subscribes to everything or to another stream's id gets nothing either."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import zmq

from morphostyle.errors import ConfigError
from morphostyle.protocol import messages as m
from morphostyle.protocol.client import Client
from morphostyle.protocol.codec import decode
from morphostyle.protocol.curve import ClientKeys
from morphostyle.protocol.limits import LIMIT_CEILINGS
from morphostyle.runtime.auth import make_keys
from morphostyle.runtime.config import WorkerConfig
from morphostyle.runtime.log import JsonLog
from morphostyle.runtime.worker import Worker


def test_a_worker_refuses_every_interface_without_curve(st, tmp_path):
    with pytest.raises(ConfigError, match="without authentication"):
        Worker(st, WorkerConfig(bind="tcp://0.0.0.0:0", pub=None), log=JsonLog.null()).start()
    with pytest.raises(ConfigError):
        Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://*:0"), log=JsonLog.null()).start()
    out = subprocess.run([sys.executable, "-m", "morphostyle", "keys", str(tmp_path / "k"), "--client", "alice"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and (tmp_path / "k" / "allowed" / "alice.key").exists()


def sub_socket(endpoint: str, keys: ClientKeys | None, topic: bytes) -> zmq.Socket:
    sock = zmq.Context.instance().socket(zmq.SUB)
    if keys is not None:
        keys.apply(sock)
    sock.setsockopt(zmq.SUBSCRIBE, topic)
    sock.connect(endpoint)
    return sock


def got_any(sock: zmq.Socket, wait_s: float) -> int:
    n, deadline = 0, time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if sock.poll(50):
            sock.recv_multipart()
            n += 1
    return n


def test_with_curve_only_allowed_keys_and_secret_topics_get_anything(st, tmp_path):
    from tests_helpers import synthetic_walk

    keys = make_keys(tmp_path / "keys", ("alice",))
    stranger = make_keys(tmp_path / "other", ("mallory",))
    server_pub = tmp_path / "keys" / "server.key"
    alice = ClientKeys.load(server_pub, keys["alice"])
    mallory = ClientKeys.load(server_pub, stranger["mallory"])
    cfg = WorkerConfig(bind="tcp://0.0.0.0:0", pub="tcp://0.0.0.0:0", curve_secret=str(keys["server"]),
                       curve_allow=str(keys["allowed"]))
    walk = synthetic_walk(240, fps=20.0).astype(np.float32)
    with Worker(st, cfg, log=JsonLog.null()).run_in_thread() as w:
        router = w.endpoint.replace("0.0.0.0", "127.0.0.1")
        pub = w.pub_endpoint.replace("0.0.0.0", "127.0.0.1")
        c = Client(router, keys=alice, timeout=10)
        opened = c.open_stream("mine", fps=20.0, mode="stream", hop=10, lookahead=4)
        topic = opened.pub_topic.encode() + b"\x00"
        assert len(opened.pub_topic) == 32
        good = sub_socket(pub, alice, topic)
        everything = sub_socket(pub, alice, b"")  # admitted, but a subscription to all is not honoured
        by_id = sub_socket(pub, alice, b"mine\x00")
        outsider = sub_socket(pub, mallory, topic)  # knows the topic, lacks an allowed key
        anonymous = sub_socket(pub, None, b"")
        time.sleep(0.5)
        for i in range(0, 240, 10):
            c.send_window("mine", positions=walk[i : i + 10])
        c.close_stream("mine")
        assert sum(len(f.frame_index) for f in c.frames("mine", timeout=60)) == 240
        n_good = 0
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if good.poll(100):
                frames = good.recv_multipart()
                assert frames[0] == topic
                msg = decode(frames[1:], LIMIT_CEILINGS)
                n_good += 1
                if isinstance(msg, m.Closed):
                    break
        assert n_good >= 24
        assert got_any(everything, 0.3) == got_any(by_id, 0.3) == got_any(outsider, 0.3) == 0
        assert got_any(anonymous, 0.3) == 0
        stats = c.stats()
        assert stats.open_streams == 0 and stats.streams == ()
        for bad in (mallory, None):
            with pytest.raises(TimeoutError):
                Client(router, keys=bad, timeout=1.5)  # no answer: the handshake is refused
        for s in (good, everything, by_id, outsider, anonymous):
            s.close(0)
        c.close()
