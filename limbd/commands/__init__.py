"""One module per CLI verb; each exposes ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.

Modules are imported only when their verb runs, so ``limbd decode`` never pays for zenoh.
"""
