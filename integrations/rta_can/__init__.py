"""rta_can: drive the arbiter from a CAN bus and replay recorded drives (extra ``can``).

- :mod:`rta_can.dbc`: strict and lenient DBC loading with every skip reported
- :mod:`rta_can.mapping`: the TOML signal map (DBC signals or raw byte layouts -> observation)
- :mod:`rta_can.decode`: frame decoding with checksum/counter checks and per-signal freshness
- :mod:`rta_can.replay`: deterministic log replay (``rta replay``)
- :mod:`rta_can.gateway`: live adapter that forwards only the controller in charge's frames
"""

__all__ = ["dbc", "decode", "gateway", "mapping", "replay"]
