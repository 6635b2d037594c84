"""The wire contract of hiermap: typed messages, key expressions, the codec, and MCAP recordings.

Imports pydantic, numpy and mcap, plus the plain data types of `hiermap.types` (no algorithms).
"""
