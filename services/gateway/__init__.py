"""The gateway: the HTTP API (FastAPI, `api/`), the web console, the SQLite job store, and the bus
client through which it asks every other service. Its own process (`python -m services.gateway`):
an HTTP client never shares a process, or a GIL, with the control loop, and the gateway can die
and come back while the arm keeps working.
"""
