"""Type stubs for the private Rust extension module thermorust._core."""
__version__: str
