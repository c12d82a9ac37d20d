"""Code two or more handover processes share: schemas, keys, session, service base, MCAP I/O."""

__version__ = "0.1.0"
