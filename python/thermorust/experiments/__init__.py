"""Experiments: the closed-loop runner and the identify -> fit -> validate -> run -> report pipeline."""
