"""CAN: drive the arbiter from a CAN bus and replay recorded drives (extra ``can``).

- :mod:`.dbc`: strict and lenient DBC loading with every skip reported
- :mod:`.mapping`: the TOML signal map (DBC signals or raw byte layouts -> observation)
- :mod:`.decode`: frame decoding with checksum/counter checks and per-signal freshness
- :mod:`.replay`: deterministic log replay (``rta replay``)
- :mod:`.gateway`: live adapter that forwards only the controller in charge's frames
"""

__all__ = ["dbc", "decode", "gateway", "mapping", "replay"]
