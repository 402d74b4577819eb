"""rta_eval: a trace-driven simulator on the authors' CARLA runs (reduced first version).

See docs/results.md for what it does and what it does not do yet.
"""

__all__ = ["sim"]
