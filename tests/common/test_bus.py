"""Transport tier: sessions on a loopback router, messages dropped and counted, liveliness."""

import json
import time

import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import DropCounter, decode, encode
from services.common.messages import IKRequest, JointState
from services.common.runtime import ServiceRuntime
from services.common.settings import ServiceSettings
from tests.conftest import wait_until

pytestmark = pytest.mark.transport


def test_publication_crosses_the_router(session, client_settings):
    got = []
    sub = session.declare_subscriber(
        keys.joint_states("arm0"), lambda s: got.append(s.payload.to_bytes())
    )
    with open_session(client_settings) as other:
        msg = JointState(stamp=time.time(), robot="arm0", name=["j1", "j2"], position=[0.1, 0.2])
        # The subscription needs a moment to propagate through the router.
        wait_until(
            lambda: other.put(keys.joint_states("arm0"), encode(msg)) or got,
            timeout=5,
            what="a sample",
        )
    sub.undeclare()
    assert JointState.model_validate_json(got[0]).position == [0.1, 0.2]


def test_malformed_messages_are_dropped_and_counted_by_kind():
    drops = DropCounter()
    assert decode(JointState, b"{not json", "joint_states", drops) is None
    assert (
        decode(
            JointState,
            json.dumps({"stamp": "nan", "robot": "arm0", "name": [], "position": [1]}).encode(),
            "joint_states",
            drops,
        )
        is None
    )
    assert decode(IKRequest, b'{"targets": [[NaN, 1]]}', "ik", drops) is None
    assert decode(IKRequest, b"x" * 9_000_000, "ik", drops) is None
    assert drops.snapshot() == {"joint_states": 2, "ik": 2}
    ok = decode(IKRequest, b'{"targets": [[0.5, 0.1]]}', "ik", drops)
    assert ok is not None and ok.targets == [[0.5, 0.1]]


def test_runtime_declares_liveliness_and_answers_stats(session, client_settings):
    with open_session(client_settings) as other, ServiceRuntime(other, "perception", "7") as rt:
        rt.drops.drop("camera_image", "bad header")
        rt.count("images")
        alive = wait_until(
            lambda: [
                str(r.ok.key_expr)
                for r in session.liveliness().get(keys.alive(), timeout=2.0)
                if r.ok
            ],
            what="liveliness token",
        )
        assert alive == ["pinnbot/alive/perception/7"]
        replies = [r.ok for r in session.get(keys.stats(), timeout=2.0) if r.ok]
        stats = json.loads(replies[0].payload.to_bytes())
        assert stats["dropped"] == {"camera_image": 1} and stats["counters"] == {"images": 1}
    gone = wait_until(
        lambda: (
            not [r for r in session.liveliness().get(keys.alive(), timeout=1.0) if r.ok] or None
        ),
        what="token removal",
    )
    assert gone


def test_settings_read_shared_zenoh_env(monkeypatch):
    monkeypatch.setenv("PINNBOT_ZENOH_CONNECT", "tcp/10.0.0.1:7447, tcp/127.0.0.1:7448")
    monkeypatch.setenv("PINNBOT_ZENOH_MODE", "peer")
    s = ServiceSettings()
    assert s.zenoh_connect == ["tcp/10.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert s.zenoh_mode == "peer" and s.zenoh_multicast is False
