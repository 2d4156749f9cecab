"""An example plug-in controller for the testbed (docs/controllers.md)."""
