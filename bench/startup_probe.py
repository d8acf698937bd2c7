"""Run one ``limbd`` verb and record the process's CPU at the first open of its input.

    python bench/startup_probe.py RESULT.json INPUT VERB [ARGS...]

runs ``python -m limbd VERB ARGS...`` in this interpreter (``runpy``, as ``-m`` does) with an
audit hook (``sys.addaudithook``) on the ``open`` event: when ``INPUT`` is opened the first time,
``time.process_time()`` (the whole process's CPU since exec: interpreter start, imports, argument
parsing) is written to ``RESULT.json`` with the heavy libraries already imported by then. That is
issue 25's start-up, "the CPU before the first byte is read"; ``bench_startup.py`` runs this for
each verb. The hook costs a few µs a call (a few ms in all, in the figure: on the safe side).
"""

from __future__ import annotations

import os
import runpy
import sys
import time

#: the libraries whose presence at the first read the result names (what a verb may not need)
WATCHED = ("numpy", "scipy", "matplotlib", "zenoh", "mcap", "msgspec", "limbd.config", "limbd.estimator.limb",
           "limbd.pipeline")


def main() -> None:
    result, target, *argv = sys.argv[1:]
    targets = {target, os.path.abspath(target)}
    seen = False

    def hook(event: str, args: tuple) -> None:
        nonlocal seen
        if seen or event != "open" or args[0] not in targets:
            return
        cpu = time.process_time()
        seen = True  # before writing: the write opens a file too
        loaded = [m for m in WATCHED if m in sys.modules]
        fd = os.open(result, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.write(fd, (f'{{"cpu_s": {cpu:.6f}, "modules": {len(sys.modules)}, '
                      f'"loaded": [{", ".join(chr(34) + m + chr(34) for m in loaded)}]}}\n').encode())
        os.close(fd)

    sys.addaudithook(hook)
    sys.path[0] = os.getcwd()  # as `python -m` has it (not this script's folder)
    sys.argv = ["limbd", *argv]  # runpy sets argv[0] to the module's path; the CLI reads argv[1:]
    runpy.run_module("limbd", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
