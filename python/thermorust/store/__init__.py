"""The run store: an SQLite historian of closed-loop runs (core columns plus named signals)."""
