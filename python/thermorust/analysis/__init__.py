"""Read-only consumers of the run store: metrics, reports and figures."""
