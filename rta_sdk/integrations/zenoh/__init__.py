"""The arbiter as a standalone service over Zenoh (extra ``zenoh``).

``rta bridge --config FILE`` or ``python -m rta_sdk.integrations.zenoh --config FILE``.
See docs/bridge.md.
"""

__all__ = ["bridge", "config", "wire"]
