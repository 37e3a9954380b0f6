"""CLI plumbing shared by the commands: argument types (:mod:`.argtypes`), logging, stop
signals and the exit-status convention (:mod:`.lifecycle`), and the runtime commands'
shared flags, mission and bus (:mod:`.runtime_args`). The commands live with their roles
(``actor/cli.py``, ``sensor/cli.py``, ``sim/``); the entry point is ``deploy/main.py``."""
