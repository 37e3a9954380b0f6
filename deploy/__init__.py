"""Deployment tooling: emulated multi-host networks (``deploy.netns``) and the files that
install tde on real hosts, containers and systemd (see docs/deployment.md)."""
