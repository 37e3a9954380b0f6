"""Tests of deploy/: packaging, Zenoh security and TLS, network namespaces."""
