"""Closed-loop driving testbed on highway-env (extra ``sim``). See docs/sim.md."""
