"""The container test (``make container-test``, ``python -m deploy.container``).

It builds deploy/Containerfile on a local Debian base and runs the container missions:
Actor + Sensor, a Sensor killed mid-mission, and deploy/compose.yaml with mutual TLS and
access control, each checked against ``tde launch`` (docs/deployment.md, "Containers").
"""
