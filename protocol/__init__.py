"""Shipped with the wheel as ``limbd.protocol`` so the daemon embeds the same contract files.

This folder is language-neutral: nothing here is Python but this marker. Read the JSON and
Markdown files directly from other languages.
"""
