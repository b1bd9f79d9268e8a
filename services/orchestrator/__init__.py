"""The orchestrator: the control loop (detections → IK → joint targets), per-stage latency, the
HTTP gateway (`api/`), the job store, and the launcher of the embedded stack.
"""
