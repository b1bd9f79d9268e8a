"""A ROS service client and action client on rmw_zenoh's wire, for the transport tests: what
rmw_zenoh_cpp's `ClientData` does (a query on the service's key, target ALL_COMPLETE, no
consolidation, the attachment with its sequence number, timestamp and GID), with rosbags' CDR."""

from __future__ import annotations

import os
import queue
import time
import uuid as uuid_lib
from typing import Any

import numpy as np
import zenoh

from services.ros2_bridge import ros_keys
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.wire import (
    CANCEL_GOAL,
    FOLLOW_JOINT_TRAJECTORY,
    GOAL_STATUS_ARRAY,
    Attachment,
    Codec,
)

FJT = FOLLOW_JOINT_TRAJECTORY


class ServiceClient:
    def __init__(self, session: zenoh.Session, codec: Codec, name: str, service_type: str):
        self.session, self.codec, self.service_type = session, codec, service_type
        self.key = ros_keys.topic_key(0, name, service_type, codec.type_hash(service_type))
        self.gid = os.urandom(16)
        self.seq = 0

    def request(self, **fields: Any) -> Any:
        return default(self.codec.store, f"{self.service_type}_Request", **fields)

    def send(self, message: Any = None, raw: bytes | None = None) -> queue.Queue:
        """The replies (message, attachment) come into the queue returned."""
        self.seq += 1
        attachment = Attachment(self.seq, time.time_ns(), self.gid).encode()
        payload = raw if raw is not None else self.codec.serialize(message)
        got: queue.Queue = queue.Queue()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is None:
                return
            att = Attachment.decode(reply.ok.attachment.to_bytes())
            body = self.codec.deserialize(
                reply.ok.payload.to_bytes(), f"{self.service_type}_Response"
            )
            got.put((body, att, str(reply.ok.key_expr)))

        self.session.get(
            self.key,
            on_reply,
            payload=payload,
            attachment=attachment,
            target=zenoh.QueryTarget.ALL_COMPLETE,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=60.0,
        )
        return got

    def call(self, message: Any, timeout: float = 10.0) -> Any:
        body, att, key = self.send(message).get(timeout=timeout)
        assert (att.sequence, att.gid) == (self.seq, self.gid)  # rmw_zenoh's reply attachment
        assert key == self.key
        return body


class ActionClient:
    """send_goal / get_result / cancel_goal clients and feedback / status subscribers."""

    def __init__(self, session: zenoh.Session, codec: Codec, action: str):
        self.codec = codec
        part = lambda p: ros_keys.action_part(action, p)
        self.send_goal = ServiceClient(session, codec, part("send_goal"), f"{FJT}_SendGoal")
        self.get_result = ServiceClient(session, codec, part("get_result"), f"{FJT}_GetResult")
        self.cancel = ServiceClient(session, codec, part("cancel_goal"), CANCEL_GOAL)
        self.feedback: queue.Queue = queue.Queue()
        self.status: queue.Queue = queue.Queue()
        for topic, type_name, into in (
            (part("feedback"), f"{FJT}_FeedbackMessage", self.feedback),
            (part("status"), GOAL_STATUS_ARRAY, self.status),
        ):
            key = ros_keys.topic_key(0, topic, type_name, codec.type_hash(type_name))
            session.declare_subscriber(
                key,
                lambda s, t=type_name, q=into: q.put(codec.deserialize(s.payload.to_bytes(), t)),
            )

    def uuid(self) -> Any:
        raw = np.frombuffer(uuid_lib.uuid4().bytes, dtype=np.uint8).copy()
        return default(self.codec.store, "unique_identifier_msgs/msg/UUID", uuid=raw)

    def goal(self, names: list[str], points: list[tuple[float, list[float]]], **fields) -> Any:
        s = self.codec.store
        T = self.codec.types
        pts = []
        for t, positions in points:
            sec = int(t)
            pts.append(
                default(
                    s,
                    "trajectory_msgs/msg/JointTrajectoryPoint",
                    positions=np.asarray(positions, dtype=np.float64),
                    time_from_start=T["builtin_interfaces/msg/Duration"](
                        sec=sec, nanosec=round((t - sec) * 1e9)
                    ),
                )
            )
        traj = default(s, "trajectory_msgs/msg/JointTrajectory", joint_names=names, points=pts)
        return default(s, f"{FJT}_Goal", trajectory=traj, **fields)

    def send(self, goal: Any) -> tuple[Any, Any]:
        """(goal id, SendGoal response)."""
        gid = self.uuid()
        return gid, self.send_goal.call(self.send_goal.request(goal_id=gid, goal=goal))

    def result(self, gid: Any) -> queue.Queue:
        return self.get_result.send(self.get_result.request(goal_id=gid))

    def cancel_goal(self, gid: Any) -> Any:
        info = default(self.codec.store, "action_msgs/msg/GoalInfo", goal_id=gid)
        return self.cancel.call(self.cancel.request(goal_info=info))
