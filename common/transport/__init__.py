"""How the nodes talk: the bus interface and everything that carries or shapes its messages.

``bus.py`` (the :class:`~common.transport.bus.Bus` interface and the in-memory hub),
``conformance.py`` (the suite every Bus must pass), ``link_model.py`` and
``link_schedulers.py`` (the link budgets applied in the bus), ``tcp_relay.py`` (a counting,
delaying TCP forwarder) and ``zenoh/`` (the Zenoh implementation and its configuration).
Nothing is imported here: ``import common.transport.bus`` pulls in no zenoh.
"""
