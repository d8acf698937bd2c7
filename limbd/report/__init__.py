"""``limbd report``: a recording turned into the gait report a clinician reads.

One job per module: ``session`` reads a recording (or processes an ``.mtb``) into compact
arrays, ``gait`` derives the per-stride table, the summary and left/right symmetry from them,
``plots`` draws the figures (matplotlib, SVG) and ``html`` writes the self-contained page.
"""
