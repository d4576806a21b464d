"""gprwarn: early warning for tunnels from the persistent homology of GPR block surveys."""

__version__ = "0.1.0"
