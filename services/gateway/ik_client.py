"""IK on the pinn service, for the gateway: one `IKRequest` (JSON) to the replica whose turn it
is for API work, and binary batches (`services.common.ik_wire`), cut into chunks over every live
replica when they are large (`services.gateway.ik_chunks`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.common import ik_wire, keys
from services.common.ik_wire import IKBatch, IKBatchAnswer
from services.common.messages import IKRequest, IKResponse
from services.common.replicas import least_loaded
from services.gateway.bus_query import BusQueries, RemoteError, ServiceUnavailable
from services.gateway.config import GatewaySettings
from services.gateway.ik_chunks import chunk_bounds, run_chunks


def _joined(parts: list[IKBatchAnswer]) -> IKBatchAnswer:
    """The chunks' answers as one, in order."""
    orientation = [p.orientation_error_rad for p in parts]
    return IKBatchAnswer(
        joint_positions=np.concatenate([p.joint_positions for p in parts]),
        reachable=np.concatenate([p.reachable for p in parts]),
        position_error_m=np.concatenate([p.position_error_m for p in parts]),
        orientation_error_rad=None
        if any(o is None for o in orientation)
        else np.concatenate(orientation),  # type: ignore[arg-type]
        model_id=parts[0].model_id,
        replica=",".join(sorted({p.replica for p in parts})),
        elapsed_ms=sum(p.elapsed_ms for p in parts),
    )


class IKRefused(Exception):
    """pinn refused a binary batch (`ok: false`): `response` says why, naming the column."""

    def __init__(self, response: IKResponse) -> None:
        super().__init__(response.error)
        self.response = response


@dataclass
class IKBatchResult:
    """A binary batch's answer, reassembled in order: the joints of every row, which replicas
    answered, in how many chunks; `answer.elapsed_ms` is pinn's solve time summed over them."""

    answer: IKBatchAnswer
    chunks: int
    replicas: list[str]


class IKClient:
    """`replicas()`: the live pinn replicas' instances; `api_key(key)`: `key` on the replica
    whose turn it is for API work (or the shared key)."""

    def __init__(
        self,
        queries: BusQueries,
        settings: GatewaySettings,
        replicas: Callable[[], list[str]],
        api_key: Callable[[str], str],
    ) -> None:
        self.queries = queries
        self.settings = settings
        self._replicas = replicas
        self._api_key = api_key

    def solve(self, request: IKRequest, timeout_s: float | None = None) -> IKResponse:
        raw = self.queries.query(
            "pinn", self._api_key(keys.PINN_IK_API), request, self._timeout(request, timeout_s)
        )
        return self.queries.decode("pinn", IKResponse, raw, "ik_response")

    async def solve_async(self, request: IKRequest, timeout_s: float | None = None) -> IKResponse:
        """`solve` awaited on the event loop (`BusQueries.query_async`): for small requests,
        whose encoding and decoding take microseconds."""
        # Rounded up to 0.1 s: `query_async` keeps one querier per key and timeout.
        timeout = math.ceil(self._timeout(request, timeout_s) * 10) / 10
        raw = await self.queries.query_async(
            "pinn", self._api_key(keys.PINN_IK_API), request, timeout
        )
        return self.queries.decode("pinn", IKResponse, raw, "ik_response")

    def _timeout(self, request: IKRequest, timeout_s: float | None) -> float:
        if timeout_s is not None:
            return timeout_s
        n = len(request.targets or request.relative_targets or [])
        # A full batch of 65,536 targets takes the pinn service a while longer than one target.
        return self.settings.infer_timeout_s + n / 20_000

    def solve_batch(self, batch: IKBatch) -> IKBatchResult:
        """A binary batch (`services.common.ik_wire`) solved by pinn: one message up to
        `infer_chunk_rows` rows (to the replica whose API turn it is), else chunks of nearly
        equal size on every live replica at once, `infer_chunks_in_flight` per replica, answered
        in order (`services.gateway.ik_chunks`). A replica that does not answer a chunk gets no
        more, and its chunk goes to another; none left: `ServiceUnavailable`. A refusal of pinn
        raises `IKRefused`, an unreadable answer `RemoteError`. Without `model_id`, every chunk
        is solved by the same model: a chunk answered by another (a deploy landed mid-batch) is
        solved again by the first chunk's."""
        bounds = chunk_bounds(batch.rows, self.settings.infer_chunk_rows)
        in_flight = self.settings.infer_chunks_in_flight
        rows = max(b - a for a, b in bounds)
        timeout = (
            self.settings.infer_timeout_s + (in_flight if len(bounds) > 1 else 1) * rows / 20_000
        )

        def solve(key: str, part: IKBatch) -> IKBatchAnswer:
            raw = self.queries.query("pinn", key, ik_wire.encode_request(part), timeout)
            return self._batch_answer(raw, part.rows)

        if len(bounds) == 1:
            answer = solve(self._api_key(keys.PINN_IK_API), batch)
            return IKBatchResult(answer, 1, [answer.replica])
        alive = self._replicas()
        first = least_loaded(self.settings.robots, alive)
        order = first + [r for r in alive if r not in first]
        targets = {r: keys.pinn_replica(r, keys.PINN_IK_API) for r in order} or {
            "shared": keys.PINN_IK_API
        }
        parts, _ = run_chunks(
            len(bounds),
            list(targets),
            lambda worker, i: solve(targets[worker], batch.rows_between(*bounds[i])),
            in_flight=in_flight,
            retryable=(ServiceUnavailable,),
        )
        if batch.model_id is None and len({p.model_id for p in parts}) > 1:
            pinned = IKBatch(**{**batch.__dict__, "model_id": parts[0].model_id})
            for i, part in enumerate(parts):
                if part.model_id != parts[0].model_id:
                    parts[i] = solve(
                        self._api_key(keys.PINN_IK_API), pinned.rows_between(*bounds[i])
                    )
        return IKBatchResult(_joined(parts), len(parts), sorted({p.replica for p in parts}))

    def _batch_answer(self, raw: bytes, rows: int) -> IKBatchAnswer:
        if not ik_wire.is_wire(raw):
            response = self.queries.decode("pinn", IKResponse, raw, "ik_response")
            if not response.ok:
                raise IKRefused(response)
            raise RemoteError("pinn", "a JSON answer to a binary batch")
        try:
            answer = ik_wire.decode_answer(raw)
        except ik_wire.WireError as exc:
            self.queries.drops.drop("ik_batch_answer", str(exc))
            raise RemoteError("pinn", f"malformed binary IK answer: {exc}") from exc
        if answer.rows != rows:
            raise RemoteError("pinn", f"pinn answered {answer.rows} rows for {rows} targets")
        return answer
