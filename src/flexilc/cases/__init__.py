"""Application cases built on the public API of :mod:`flexilc.core`."""
