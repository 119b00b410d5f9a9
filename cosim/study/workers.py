"""The local pool's worker processes: forked from a clean forkserver, with this module as their main.

multiprocessing starts a worker by importing the parent's ``__main__`` again (its file or its
module name), so that what it defines can be unpickled there. A sweep's tasks hold nothing of
the user's ``__main__``, and importing it again runs the user's script again: a plain script
calling :func:`cosim.sweep` without ``if __name__ == "__main__":`` would start the sweep anew in
every worker, and a script read from stdin (``python - <<EOF``) has no file to import. So the
workers of :class:`~cosim.study.pools.LocalPool` take this module as their main, whatever the
parent's is: a script, stdin, a notebook, ``python -c``.
"""
from __future__ import annotations

import contextlib
import threading
from multiprocessing import context, spawn

_PATCH = threading.Lock()


@contextlib.contextmanager
def _our_main():
    """While a worker is started: the preparation data it gets names this module as its main."""
    with _PATCH:
        original = spawn.get_preparation_data

        def prepared(name):
            data = original(name)
            data.pop("init_main_from_path", None)
            data["init_main_from_name"] = __name__
            return data

        spawn.get_preparation_data = prepared
        try:
            yield
        finally:
            spawn.get_preparation_data = original


class _ForkServerProcess(context.ForkServerProcess):
    @staticmethod
    def _Popen(process_obj):
        with _our_main():
            return context.ForkServerProcess._Popen(process_obj)


class _SpawnProcess(context.SpawnProcess):
    @staticmethod
    def _Popen(process_obj):
        with _our_main():
            return context.SpawnProcess._Popen(process_obj)


class _ForkServerContext(context.ForkServerContext):
    Process = _ForkServerProcess


class _SpawnContext(context.SpawnContext):
    Process = _SpawnProcess


def worker_context(preload: list[str]):
    """A forkserver context (spawn where there is none) whose workers never import the parent's ``__main__``;
    the forkserver imports the modules ``preload`` once, and nothing of ``__main__``."""
    try:
        ctx = _ForkServerContext()
        ctx.set_forkserver_preload(preload)
    except ValueError:  # pragma: no cover - no forkserver on this platform
        ctx = _SpawnContext()
    return ctx
