"""The pinn node's IK queryables: which thread answers each query, the reply and the counts.

`PINN_IK` (the control loop's) and `PINN_IK_API` (everyone else's: the gateway's `POST /infer`):
`IKRequest` → `IKResponse`, always a normal reply. A loop query is answered on the Zenoh thread
that received it; an API query on the API worker thread, so that an HTTP batch of 65,536 targets
never stands between the loop and its answer (small ones on Zenoh's thread too when
`PinnSettings.inline_api_bytes` is set). A request that does not validate
(or names neither `targets` nor `relative_targets`, ...) answers `ok: false` with an `error`
naming the field and is counted as dropped (`ik`). What the answer is comes from
`services.pinn.ik_requests` (no Zenoh); this module is the transport around it. A loop query
that asks for it (`IKRequest.publish_target`) has its joint target put on the bus before the
reply (`services.pinn.node_targets`). Each small loop query is also remembered, after its
reply, by `services.pinn.warm.LoopWarmer`: when the robot's next detection is published, the
node rehearses it (`rehearse`), so that the query that follows meets warm caches.

Binary batches (`services.common.ik_wire`, what the gateway sends for an Arrow `POST /infer`)
come on `PINN_IK_API` too, told apart by their first bytes (`ik_wire.MAGIC`): decoded into numpy
views of the payload, solved from those arrays (`ik_requests.answer_batch`) and answered in the
same binary format; a refused one answers the usual `IKResponse` JSON (`ok: false`, the error
naming the column). The loop's `PINN_IK` takes JSON only.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh
from pydantic import ValidationError

from services.common import ik_wire, loop_targets
from services.common.codec import MAX_JSON_BYTES, encode, to_bytes, validation_summary
from services.common.messages import IKRequest, IKResponse
from services.common.priority import normal_thread
from services.common.runtime import ServiceRuntime
from services.pinn import ik_requests
from services.pinn.ik_requests import BadRequest
from services.pinn.node_targets import TargetPublisher
from services.pinn.serving import ServedModels
from services.pinn.warm import LoopWarmer

log = logging.getLogger(__name__)

INLINE_IK_BYTES = 16 * 1024
"""IK requests up to this size (a few hundred targets) are solved on the receiving Zenoh thread."""


class IKQueries:
    """The callbacks of the two IK queryables (`on_loop`, `on_api`), declared by the node with
    `indirect=False`; `close` once they are undeclared."""

    def __init__(
        self,
        served: ServedModels,
        runtime: ServiceRuntime,
        instance: str,
        cells=None,
        inline_api_bytes: int = 0,
        targets: TargetPublisher | None = None,
        rehearse_max_solve_ms: float | None = None,
    ) -> None:
        self.served = served
        self.targets = targets
        """Publishes the loop's joint targets it asks for (`IKRequest.publish_target`); None:
        none are (the answer says `withheld: unpublished`)."""
        self.inline_api_bytes = inline_api_bytes
        self.cells = cells
        self.runtime = runtime
        self.instance = instance
        # Under a real-time pinn (PINNBOT_REALTIME_PRIORITY) only the loop's queries, answered on
        # Zenoh's threads, keep the priority: batches and the API's work do not preempt the loop.
        self._batch_pool = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="ik-batch", initializer=normal_thread
        )
        self._api_pool = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="ik-api", initializer=normal_thread
        )
        self._answered = threading.local()
        """(robot, solve ms or None) of the loop query this thread answered last."""
        self.warmer = (
            LoopWarmer(self.rehearse, rehearse_max_solve_ms)
            if rehearse_max_solve_ms is not None
            else None
        )
        """Rehearses a robot's last loop query when its next detection is published (the node
        feeds it the detections); None: no rehearsals."""

    def close(self) -> None:
        """Finish the answer in progress on each thread; the queued ones are dropped."""
        self._batch_pool.shutdown(wait=True, cancel_futures=True)
        self._api_pool.shutdown(wait=True, cancel_futures=True)

    def on_loop(self, query: zenoh.Query) -> None:
        """Runs on the Zenoh thread that received the query (declared `indirect=False`): a small
        request is answered right here (tens of microseconds, no hand-over to another thread);
        a big batch goes to the batch thread, so that it does not hold up the network thread."""
        received = time.perf_counter()
        try:
            raw = to_bytes(query.payload)
        except Exception:  # noqa: BLE001
            raw = b"\xff"  # unreadable: answered as malformed below
        if len(raw) <= INLINE_IK_BYTES:
            self._answered.last = None
            self._reply(query, raw, received=received)
            last = self._answered.last
            if self.warmer is not None and last is not None:  # after the reply: off its path
                self.warmer.arrived(last[0], raw, received, last[1])
            return
        try:
            self._batch_pool.submit(self._reply, query, raw, True)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def on_api(self, query: zenoh.Query) -> None:
        """A small JSON query is answered here, on the Zenoh thread; the rest (batches, binary
        ones whatever their size) wait their turn on the API thread."""
        try:
            raw = to_bytes(query.payload)
        except Exception:  # noqa: BLE001
            raw = b"\xff"
        if len(raw) <= self.inline_api_bytes and not ik_wire.is_wire(raw):
            self.runtime.count("ik_api_inline")
            self._reply(query, raw, api=True)
            return
        try:
            self._api_pool.submit(self._reply, query, raw, True, True)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def _reply(
        self,
        query: zenoh.Query,
        raw: bytes,
        drop: bool = False,
        api: bool = False,
        received: float | None = None,
    ) -> None:
        try:
            # Binary batches on the API key only: a loop query is JSON whatever it starts with.
            binary = api and ik_wire.is_wire(raw)
            response = (
                self.answer_binary(raw)
                if binary
                else self.answer(raw, loop=not api, received=received)
            )
            # express: sent at once, not held back to batch with other messages.
            query.reply(
                query.key_expr,
                response if isinstance(response, bytes) else response.model_dump_json().encode(),
                express=True,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
            )
        except Exception as exc:  # a callback never raises
            log.exception("IK reply failed")
            with contextlib.suppress(Exception):  # the query may have ended meanwhile
                query.reply(
                    query.key_expr,
                    encode(IKResponse(ok=False, error=f"internal error: {type(exc).__name__}")),
                )
        finally:
            if drop:  # replied from another thread: end the query now
                with contextlib.suppress(Exception):  # the query may have ended meanwhile
                    query.drop()

    def answer(self, raw: bytes, loop: bool = False, received: float | None = None) -> IKResponse:
        """The answer to a JSON request; on the loop's key (`loop`) its joint target published
        first when the request asks for it (`received`: `perf_counter()` when the query came)."""
        self.runtime.count("ik_requests")
        try:
            if len(raw) > MAX_JSON_BYTES:
                raise BadRequest(f"payload of {len(raw)} bytes exceeds {MAX_JSON_BYTES}", "body")
            request = IKRequest.model_validate_json(raw)
        except ValidationError as exc:
            reason = validation_summary(exc)
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        except BadRequest as exc:
            reason = f"{exc.field}: {exc}"
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        response, refused = self._solve(request)
        if refused:  # a malformed request: nothing to publish for
            return response
        if loop:
            cheap = response.ok and not request.avoid_collisions
            self._answered.last = (request.robot, response.elapsed_ms if cheap else None)
        if loop and request.publish_target:
            if self.targets is None:
                response.withheld = loop_targets.UNPUBLISHED
            else:
                self.targets.publish(request, response, received)
        return response

    def answer_request(self, request: IKRequest) -> IKResponse:
        """The answer to a request decoded already, counted as a bus request is: what the
        `/compute_ik` pinn hosts asks (`services.pinn.ros_compute_ik`), no bus between."""
        self.runtime.count("ik_requests")
        return self._solve(request)[0]

    def _solve(self, request: IKRequest) -> tuple[IKResponse, bool]:
        """(the answer, whether the request was malformed: dropped and counted, `ok: false`)."""
        try:
            response = ik_requests.answer(request, self.served, self.instance, self.cells)
        except BadRequest as exc:
            reason = f"{exc.field}: {exc}"
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason), True
        if response.ok:
            self.runtime.count("ik_targets", len(response.joint_positions))
            self.runtime.record_latency("ik_solve", response.elapsed_ms)
        else:
            self.runtime.count("ik_refused")
        return response, False

    def rehearse(self, raw: bytes) -> None:
        """The loop's answer to `raw` (a request answered before) with nothing published,
        counted or remembered: what `LoopWarmer` runs so that the next query meets warm caches.
        Only the rehearsals themselves are counted (`ik_rehearsals`)."""
        self.runtime.count("ik_rehearsals")
        request = IKRequest.model_validate_json(raw)
        response = ik_requests.answer(request, self.served, self.instance, self.cells)
        if request.publish_target and self.targets is not None:
            self.targets.rehearse(request, response)
        response.model_dump_json().encode()

    def answer_binary(self, raw: bytes) -> bytes | IKResponse:
        """A binary batch's answer (`ik_wire` bytes), or the refusal as an `IKResponse`."""
        self.runtime.count("ik_requests")
        self.runtime.count("ik_binary_requests")
        try:
            batch = ik_wire.decode_request(raw)
            response = ik_requests.answer_batch(batch, self.served, self.instance)
        except ik_wire.WireError as exc:
            reason = f"{exc.field}: {exc}" if not str(exc).startswith(f"{exc.field}:") else str(exc)
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        except BadRequest as exc:
            reason = f"{exc.field}: {exc}"
            self.runtime.drops.drop("ik", reason)
            return IKResponse(ok=False, error=reason)
        if isinstance(response, IKResponse):
            self.runtime.count("ik_refused")
            return response
        self.runtime.count("ik_targets", response.rows)
        self.runtime.record_latency("ik_solve", response.elapsed_ms)
        return ik_wire.encode_answer(response)
