"""jaxloc: implicit robot localization through prediction, in JAX."""

__version__ = "0.1.0"
