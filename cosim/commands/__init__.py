"""The ``cosim`` commands, one module each (run, build, validate, sweep, export), sharing :mod:`.common`."""
