"""limbd's build: pure Python, plus the hot path compiled with mypyc where the host can.

``pip install .`` (a wheel) compiles the modules of ``limbd/hot_path.py`` from their own typed
source with mypyc and the host's C compiler, beside the pure-Python files. It stays pure Python,
and says so in one line, when:

* ``LIMBD_PURE_PYTHON=1`` is set;
* the install is editable (``pip install -e .``): a compiled module beside its ``.py`` would
  shadow every later edit of that file, so a working tree always runs its source;
* mypyc or the C compiler fails: a host without a compiler still gets a working limbd.

Compiled code must give the same bits as the pure-Python path (tests/test_compiled_path.py):
``-ffp-contract=off`` keeps the C compiler from fusing ``a * b + c`` into one FMA instruction
(GCC's default where the target has FMA, e.g. the Pi's aarch64), which CPython's own float
arithmetic never does and which changes the last bit of a sum.
"""

from __future__ import annotations

import os
import runpy
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
#: the commands that produce an installable build (not egg_info, sdist or editable_wheel)
BUILD_COMMANDS = {"bdist_wheel", "build", "build_ext", "install"}
#: FMA contraction off (see the module docstring); mypyc's own flags stay
EXTRA_COMPILE_ARGS = ["-ffp-contract=off"]


def _say(msg: str) -> None:
    print(f"limbd setup: {msg}", file=sys.stderr)


def _hot_path_sources() -> list[str]:
    modules = runpy.run_path(str(HERE / "limbd" / "hot_path.py"))["HOT_PATH_MODULES"]
    return [str(Path(*m.split(".")).with_suffix(".py")) for m in modules]


def _compiled_extensions() -> list:
    """The mypyc extensions, or none (pure Python) with the reason said once."""
    if os.environ.get("LIMBD_PURE_PYTHON", "") not in ("", "0"):
        _say("LIMBD_PURE_PYTHON is set: pure Python")
        return []
    if not BUILD_COMMANDS.intersection(sys.argv[1:]):
        return []  # metadata, an sdist or an editable install: the source as it is
    try:
        from mypyc.build import mypycify

        os.chdir(HERE)  # mypyc names modules by their paths relative to here
        # --no-site-packages: numpy & co. are Any to mypyc whether or not the build env has them,
        # so an isolated `pip install .` and a --no-build-isolation build compile the same code
        exts = mypycify(["--ignore-missing-imports", "--no-site-packages", *_hot_path_sources()], opt_level="3")
    except (Exception, SystemExit) as exc:  # mypyc exits on a type error
        _say(f"mypyc could not compile the hot path ({exc!r}): pure Python")
        return []
    for ext in exts:
        ext.extra_compile_args = [*ext.extra_compile_args, *EXTRA_COMPILE_ARGS]
    return exts


class OptionalBuildExt(build_ext):
    """Build the compiled hot path, or nothing: a failed C build leaves a pure-Python install.

    All or none: every compiled module imports mypyc's one shared library, so a partial build
    would leave modules that fail to import; on any failure every built file is removed. (The
    wheel keeps the platform tag it was named with before the build: a pure wheel for this
    interpreter.)
    """

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:
            for path in self.get_outputs():
                Path(path).unlink(missing_ok=True)
            _say(f"the C build of the hot path failed ({type(exc).__name__}; pip -v shows the compiler's output): "
                 "pure Python")


setup(ext_modules=_compiled_extensions(), cmdclass={"build_ext": OptionalBuildExt})
