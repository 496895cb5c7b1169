"""``thermorust watch``: a live page of a running (or finished) run, served from the run store.

A read-only consumer of the store except for one thing, the operator's stop request
(:meth:`thermorust.store.run_store.RunStore.request_stop`), which the closed-loop runner polls once
per period. See ``docs/live-view.md``.
"""

from thermorust.watch.reader import RunReader, minmax_indices
from thermorust.watch.server import Watcher

__all__ = ["RunReader", "Watcher", "minmax_indices"]
