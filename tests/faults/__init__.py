"""Fault injection (real processes, network namespaces) and the Actor's payload log."""
