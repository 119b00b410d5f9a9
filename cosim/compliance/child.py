"""One dynamic check in a process of its own: ``python -m cosim.compliance.child CHECK CONFIG RESULT TRACE``.

CONFIG is the JSON that ``suite.py`` writes (the extracted FMU's folder, its
:class:`ModelInfo` and the options); the result (problems, or a skip reason) is
written as JSON to RESULT, so that whatever the FMU prints does not matter. Each FMI
call is appended to TRACE before it is made: the last line names the call during
which the process crashed or hung.
"""
from __future__ import annotations

import json
import os
import sys
import traceback
from dataclasses import asdict
from pathlib import Path


def run(check: str, config: dict, trace_fd: int | None) -> dict:
    if config.get("fmi") == 3:  # an FMI 3.0 FMU: its own checks (fmi3_checks.py)
        from .fmi3_checks import run_check

        return run_check(check, config, trace_fd)
    from .dynamic import CHECKS, binary_exports
    from .harness import Context, Failed, Skip
    from .fmi2 import Library
    from .model import ModelInfo
    from .static import binary_refusal, platform_binary

    info = ModelInfo.from_dict(config["info"])
    root = Path(config["root"])
    refusal = binary_refusal(root, info)
    if refusal is not None:
        return {"problems": [{"check": check, "location": "dlopen", "message": f"{refusal}: not loaded"}]}
    binary = platform_binary(root, info)
    try:
        lib = Library(os.path.realpath(binary), trace_fd)  # the path just checked, every link followed
    except OSError as e:
        return {"problems": [{"check": check, "location": f"dlopen({binary.relative_to(root).as_posix()})",
                              "message": f"the binary cannot be loaded: {e}"}]}
    ctx = Context(info, root, lib, config.get("options", {}))
    if check == "binary.exports":
        return {"exports": binary_exports(ctx)}
    try:
        problems = CHECKS[check](ctx)
    except Skip as e:
        return {"skipped": True, "note": str(e)}
    except Failed as e:
        from .report import Problem

        problems = [Problem(check, e.location, e.message)]
    except AttributeError as e:  # a function missing from the binary
        return {"problems": [{"check": check, "location": lib.path.name, "message": f"cannot call: {e}"}]}
    return {"problems": [dict(asdict(p), check=check) for p in problems], "note": ctx.note}


def main(argv=None) -> int:
    check, config_file, result_file, trace_file = (argv or sys.argv[1:])[:4]
    config = json.loads(Path(config_file).read_text())
    fd = os.open(trace_file, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        result = run(check, config, fd)
    except Exception as e:  # a bug here, or an exception out of the FMU's host side: still a result
        result = {"problems": [{"check": check, "location": "cosim validate",
                                "message": f"the check raised {type(e).__name__}: {e}",
                                "traceback": traceback.format_exc()}]}
    part = result_file + ".part"
    Path(part).write_text(json.dumps(result))
    os.replace(part, result_file)
    os.close(fd)
    # leave at once: an FMU's exit handlers (or its threads) cannot change the result any more
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":  # pragma: no cover
    main()
