"""The embedded default: a Zenoh router and every service as processes on this machine
(`EmbeddedStack`), the launcher behind `make up` (`python -m services.stack`) and the demo behind
`make demo` (`python -m services.stack.demo`).
"""
