"""Baseline controllers on the same Controller protocol (decentralized PI, learned policies)."""
