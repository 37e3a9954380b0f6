"""Tests of sensor/: the encoder and the Sensor's node logic."""
