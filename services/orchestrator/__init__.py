"""The orchestrator: the control loop only (detections → IK → joint targets), its per-stage
latency, and the `loop/latency` and `loop/state` queryables through which the gateway sees it.
"""
