"""The car model (MJCF), installed as the data package ``testbed.mjcf``."""
