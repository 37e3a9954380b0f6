"""Tests of watching a mission live: the view messages, the viewer's state, tde view."""
