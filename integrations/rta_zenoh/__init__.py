"""rta_zenoh: the arbiter as a standalone service over Zenoh (extra ``zenoh``).

``rta bridge --config FILE`` or ``python -m rta_zenoh --config FILE``. See docs/bridge.md.
"""

__all__ = ["bridge", "config", "wire"]
