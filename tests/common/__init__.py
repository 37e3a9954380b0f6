"""Tests of common/: the numeric core, the codec, the maps, the in-memory bus."""
