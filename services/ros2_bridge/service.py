"""One ROS service server of the bridge on rmw_zenoh's wire (`rmw_zenoh_cpp/src/detail/
rmw_service_data.cpp`, `rmw_client_data.cpp`):

    key     <domain>/<service>/<pkg>::srv::dds_::<Name>_/<hash of pkg/srv/Name>  (a queryable,
            `complete`), and an `SS` liveliness token with the same type and hash
    request a query (target ALL_COMPLETE, no consolidation, no timeout: actions hold their
            `get_result` for as long as the goal runs) whose payload is the `<Name>_Request`'s
            CDR and whose attachment is the client's (sequence number, timestamp, GID)
    reply   on the service's key, the `<Name>_Response`'s CDR, the attachment with the request's
            sequence number and the client's GID and the server's timestamp

A request that does not decode (bad CDR, no attachment) is dropped and counted under the
service's kind; the client then waits for nothing, as rmw_zenoh's server leaves it.

Which thread handles a request: with `workers` ≥ 1, the bridge's worker threads (a queue between
Zenoh's thread and them), for handlers that block (an action's `send_goal` waits on the robot's
executor). With `workers=0`, the Zenoh thread that received the query, straight after decoding it
(no hand-over: `/compute_ik`, whose every hand-over between threads cost more than its work). Such
a handler must not block on Zenoh (a `session.get` waited on from a Zenoh thread can deadlock the
session): it asks with a reply callback and replies from that callback. The query stays open until
`Request.reply` (Zenoh finalizes a query once its last reference is dropped), from any thread.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from services.common.codec import to_bytes
from services.ros2_bridge import ros_keys
from services.ros2_bridge.wire import Attachment, Codec, WireError

log = logging.getLogger(__name__)

QUEUE = 32


class Request:
    """A request taken: its message, and the one reply it gets (from any thread, once)."""

    def __init__(
        self,
        service: RosService,
        query: zenoh.Query,
        message: Any,
        attachment: Attachment,
        received: float = 0.0,
    ):
        self.service = service
        self.received = received
        """perf_counter when the query came in, before its CDR was decoded."""
        self.query = query
        self.message = message
        self.attachment = attachment
        self._once = threading.Lock()  # the first reply wins, whichever thread sends it

    def reply(self, response: Any) -> None:
        if not self._once.acquire(blocking=False):
            return
        s = self.service
        a = Attachment(self.attachment.sequence, time.time_ns(), self.attachment.gid)
        try:
            self.query.reply(
                s.key,
                s.codec.serialize(response),
                encoding=zenoh.Encoding.APPLICATION_CDR,
                attachment=a.encode(),
                express=s.express,
            )
        except Exception as exc:  # noqa: BLE001 - the client may be gone, the session closing
            log.debug("reply on %s failed: %s", s.key, exc)
        finally:
            self.query.drop()


class RosService:
    """`handler(request)` must call `request.reply(...)` (now or later, from any thread);
    `workers=0`: it runs on Zenoh's receiving thread and must not block (module docstring)."""

    def __init__(
        self,
        bridge: Any,
        service_type: str,
        key: str,
        token: str,
        handler: Callable[[Request], None],
        kind: str,
        workers: int = 1,
        express: bool = False,
    ) -> None:
        """On `bridge`'s session and codec; bad requests counted in its runtime's drops.
        `express`: replies sent at once, not batched, so they may overtake the bridge's samples
        sent before them (an action's result must not pass its status: not for actions)."""
        session: zenoh.Session = bridge.session
        self.codec: Codec = bridge.codec
        self.key = key
        self.kind = kind
        self.express = express
        self.request_type = f"{service_type}_Request"
        self.response_type = f"{service_type}_Response"
        self._handler = handler
        self._drop = bridge.runtime.drops.drop
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE)
        self._stop = threading.Event()
        self._inline = workers == 0
        self._threads = [
            threading.Thread(target=self._work, name=f"srv-{kind}-{i}", daemon=True)
            for i in range(workers)
        ]
        for thread in self._threads:
            thread.start()
        self._queryable = session.declare_queryable(
            key, zenoh.handlers.Callback(self._on_query, indirect=False), complete=True
        )
        self._token = session.liveliness().declare_token(token)

    def response(self, **fields: Any) -> Any:
        return self.codec.types[self.response_type](**fields)

    def _on_query(self, query: zenoh.Query) -> None:
        received = time.perf_counter()
        try:
            if query.attachment is None:
                raise WireError("request without rmw_zenoh's attachment")
            attachment = Attachment.decode(to_bytes(query.attachment))
            if query.payload is None:
                raise WireError("request without a payload")
            message = self.codec.deserialize(to_bytes(query.payload), self.request_type)
        except (WireError, ValueError) as exc:
            self._drop(self.kind, str(exc))
            return
        request = Request(self, query, message, attachment, received)
        if self._inline:
            self._handle(request)
            return
        try:
            self._queue.put_nowait(request)
        except queue.Full:
            self._drop(self.kind, "busy: request queue full")

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                request = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            self._handle(request)

    def _handle(self, request: Request) -> None:
        try:
            self._handler(request)
        except Exception as exc:  # a Zenoh callback never raises, a worker never ends
            self._drop(self.kind, f"{type(exc).__name__}: {exc}")
            log.warning("%s handler failed", self.kind, exc_info=True)

    def undeclare(self) -> None:
        self._stop.set()
        for entity in (self._token, self._queryable):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001, S110 - the session may be closing
                pass
        for thread in self._threads:
            thread.join(timeout=1.0)


def declare_service(
    bridge: Any,
    name: str,
    service_type: str,
    handler: Callable[[Request], None],
    kind: str,
    workers: int = 1,
    express: bool = False,
) -> RosService:
    """A ROS service server of `bridge` (`name` relative to its namespace, or absolute), its
    `SS` token among the bridge's entities."""
    name = ros_keys.fully_qualified(bridge.s.namespace, name)
    token = bridge._token(ros_keys.SERVICE_SERVER, name, service_type, ros_keys.QOS_SERVICE)
    key = bridge._key(name, service_type)
    srv = RosService(bridge, service_type, key, token, handler, kind, workers, express)
    bridge._entities.append(srv)
    return srv
