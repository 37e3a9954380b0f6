"""Tests of bench/: the benchmarks behind tde bench."""
