"""One ROS publisher of the bridge on rmw_zenoh's wire: its data key, its `MP` liveliness token,
and the attachment rmw_zenoh puts on every sample (sequence number, timestamp, GID).

A TRANSIENT_LOCAL publisher (`cache_depth` set: `robot_description`, `/tf_static`) is a Zenoh
advanced publisher, as rmw_zenoh declares it (`rmw_zenoh_cpp/src/detail/rmw_publisher_data.cpp`):
a cache of the last `depth` samples that late subscribers query (rmw_zenoh's advanced subscriber
with `history`, `detect_late_publishers`), publisher detection (its own liveliness token, so a
subscriber that came first queries it when it appears), and, being reliable, sample miss
detection with a sporadic heartbeat every 500 ms (SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD).
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import zenoh
import zenoh.ext

from services.ros2_bridge.wire import Attachment, Codec, gid_for

HEARTBEAT_S = 0.5
"""rmw_zenoh's sporadic heartbeat period for a reliable TRANSIENT_LOCAL publisher."""


class RosPublisher:
    def __init__(
        self,
        session: zenoh.Session,
        codec: Codec,
        key: str,
        token: str,
        express: bool = False,
        cache_depth: int | None = None,
    ) -> None:
        self.codec = codec
        self.key = key
        self.gid = gid_for(token)
        self._seq = 0
        self._lock = threading.Lock()
        if cache_depth is None:
            self._pub = session.declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_CDR, express=express
            )
        else:
            self._pub = zenoh.ext.declare_advanced_publisher(
                session,
                key,
                encoding=zenoh.Encoding.APPLICATION_CDR,
                express=express,
                reliability=zenoh.Reliability.RELIABLE,
                cache=zenoh.ext.CacheConfig(cache_depth),
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
                ),
                publisher_detection=True,
            )
        self._token = session.liveliness().declare_token(token)

    def put(self, message: Any) -> None:
        payload = self.codec.serialize(message)
        with self._lock:
            self._seq += 1
            seq = self._seq
            # under the lock: a cached publisher's samples must reach its cache in order
            self._pub.put(payload, attachment=Attachment(seq, time.time_ns(), self.gid).encode())

    def undeclare(self) -> None:
        for entity in (self._token, self._pub):
            undeclare(entity)


def undeclare(entity: Any) -> None:
    if entity is None:
        return
    with contextlib.suppress(Exception):  # the session may be closing
        entity.undeclare()
