"""The Plant protocol, its simulated implementation, and the one zone-averaging path for camera frames."""
