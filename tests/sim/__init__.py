"""Tests of sim/: episodes, methods, metrics, figures and the tde sim command."""
