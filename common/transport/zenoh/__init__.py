"""The Zenoh bus: ``bus.py`` (:class:`~common.transport.zenoh.bus.ZenohBus`, the router),
``config.py`` (peer, client and router configs), ``endpoints.py`` (endpoint and id checks,
free ports; no zenoh import) and ``tls_probe.py`` (why a ``tls/`` link does not come up).
Nothing is imported here, so ``common.transport.zenoh.endpoints`` stays zenoh-free.
"""
