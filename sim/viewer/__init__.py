"""``tde view``: watch a mission live in a browser, from any machine of its Zenoh network.

:mod:`sim.viewer.cli` (the command: a read-only Zenoh peer), :mod:`sim.viewer.state` (what
the messages seen so far say, as JSON), :mod:`sim.viewer.server` (the local web page and
its JSON and Server-Sent-Events endpoints; the page itself is ``page.html``) and
:mod:`sim.viewer.process` (``tde view`` as a child process of other code).
``docs/viewer.md``.
"""
