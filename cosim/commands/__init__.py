"""The ``cosim`` commands, one module each (``run``, ``build``, ``validate``, ``sweep``, ``export``), and what they share (:mod:`~cosim.commands.common`)."""
