"""The per-sample hot path that ``pip install .`` compiles with mypyc, and how to tell it ran.

Why compiled: ``limbd process`` re-runs a study's recordings in one Python process, and there the
processing loop (decode, estimate, encode) is the cost; in pure Python it ran at 0.38x the speed of
gaitmap's numba-compiled RtsKalman on the same samples (issue 25). mypyc compiles these modules from
the very same typed source (no second implementation, no hand-written C), so the pure-Python path
stays what the tests run and what a host without a C compiler gets.

The list is read by ``setup.py`` with ``runpy`` (this file imports nothing of limbd, so the build
needs none of limbd's dependencies) and by :func:`compiled_modules`, which the CLI's ``--version``
and the tests use. Chosen from the profile of ``limbd process --out`` on a real foot walk: the
estimator's per-sample modules, the pipeline and decoder it is fed by, the raw-frame encoder, the
Foxglove views, the wire rounding and the recorder's pose gate (the daemon's live path runs the
same modules).
Left out, and why: ``estimator/config.py`` (a table of keys: nothing in it runs per sample),
``xbus/mtdata.py`` (its decoder is generated at run time with ``exec``), the recorder (its tests
replace its functions), ``sinks/sink.py`` (its fan-out rebinds methods per instance).
"""

from __future__ import annotations

import importlib

HOT_PATH_MODULES: tuple[str, ...] = (
    "limbd.estimator.alignment",
    "limbd.estimator.chain",
    "limbd.estimator.frame",
    "limbd.estimator.hardiron",
    "limbd.estimator.joints",
    "limbd.estimator.limb",
    "limbd.estimator.madgwick",
    "limbd.estimator.navfilter",
    "limbd.estimator.orientation",
    "limbd.estimator.phase",
    "limbd.estimator.pose",
    "limbd.estimator.quat",
    "limbd.estimator.stance",
    "limbd.estimator.strapdown",
    "limbd.estimator.strides",
    "limbd.estimator.types",
    "limbd.estimator.validity",
    "limbd.outputs",
    "limbd.pipeline",
    "limbd.sinks.foxglove",
    "limbd.sinks.pose_gate",
    "limbd.sinks.raw_frames",
    "limbd.sinks.rounding",
    "limbd.xbus.frame",
    "limbd.xbus.stream",
)

#: What a wheel of limbd is built from (pyproject.toml's packages, its readme, the build script):
#: what ``bench/_common.copy_build_sources`` copies for ``tests/test_compiled_path.py`` and the
#: benches to build the wheel ``pip install .`` would, and what the benches' cached build is keyed on.
BUILD_SOURCES: tuple[str, ...] = ("limbd", "protocol", "pyproject.toml", "setup.py", "README.md")


def compiled_modules() -> list[str]:
    """The hot-path modules this interpreter loaded from a compiled extension (empty: pure Python)."""
    out = []
    for name in HOT_PATH_MODULES:
        path = getattr(importlib.import_module(name), "__file__", "") or ""
        if not path.endswith(".py"):
            out.append(name)
    return out
