"""CAN: drive the arbiter from a CAN bus and replay recorded drives (extra ``can``).

- :mod:`.dbc`: strict and lenient DBC loading with every skip reported
- :mod:`.mapping`: the TOML signal map (DBC signals or raw byte layouts -> observation);
  shipped maps ``toyota_speed`` and ``honda_speed`` by name
- :mod:`.checks`: the checksum registry (Toyota, Honda, plug-ins) and the counter rule
- :mod:`.decode`: frame decoding with the checks, per-signal freshness, the speed check
- :mod:`.logs`: log files by format, with damage found and counted (MF4: extra ``mf4``)
- :mod:`.replay`: deterministic log replay (``rta replay``) and its exit codes
- :mod:`.report`: the replay's JSON summary and timeline PNG (extra ``plot``)
- :mod:`.gateway`: live adapter that forwards only the controller in charge's frames
"""

__all__ = ["checks", "dbc", "decode", "gateway", "logs", "mapping", "replay", "report"]
