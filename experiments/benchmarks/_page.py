"""Writing a benchmark's results page without losing its history (shared by the benchmark scripts here).

A page is the generated part (title, how it was made, the printed table) followed by dated ``## ...`` sections
written by hand after each change (before/after numbers, what moved and why). Re-running a benchmark replaces the
generated part and keeps those sections.
"""
from __future__ import annotations

import os


def write_page(path, generated):
    """Write ``generated`` to ``path``, followed by the ``## ...`` sections of the page already there."""
    history = ""
    if os.path.exists(path):
        with open(path) as fh:
            old = fh.read()
        cut = old.find("\n## ")
        history = old[cut:] if cut >= 0 else ""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        fh.write(generated.rstrip("\n") + "\n" + history)
