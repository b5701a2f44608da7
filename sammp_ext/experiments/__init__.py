"""Experiments built on the library: simulation-to-real transfer (``transfer``)."""
