"""Bags: the MCAP recorder (format, QoS, metadata, writer, recovery, recording node, CLI) and the reader."""
