"""``ladpipe replay``: a recorded log run through a shipped policy as the chair would run it, and scored as the
sweep scores it.

The chair's side (what it holds at a tick, how it predicts) is :mod:`ladpipe.runtime`; this package adds what
only a lab does with a log: reading it through the log readers :mod:`ladpipe.ingest` uses, finding the
demonstrator's command in reaction to each tick, and writing the ticks (:mod:`ladpipe.replay.record`).
"""

from ladpipe.replay.run import observe_at, reaction_delay, replay_log

__all__ = ["observe_at", "reaction_delay", "replay_log"]
