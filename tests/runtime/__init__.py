"""Tests of the distributed runtime: the Zenoh bus and configs, missions, tde launch."""
