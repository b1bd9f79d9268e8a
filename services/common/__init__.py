"""What every pinnbot service shares: Zenoh settings and session, key expressions, messages."""
