"""The frame pairs a variant matches: a window over the sequence, and the revisits beyond it.

- :mod:`.window`: all pairs (exhaustive) or a temporal window of +-K frames, widened where
  the chain of matches is weak; the variant's ``pairs`` config and its checks.
- :mod:`.revisits`: far-apart frames that see the same place, retrieved by a global
  descriptor and kept only when geometry and time agree (``pairs.revisits``).

The window's pairs are the pair stage's list; the match stage widens the window and adds
the verified revisits, since both need the features and the matcher.
"""
from __future__ import annotations

from . import revisits
from .window import default_conf, exhaustive_pairs, load_conf, make_pairs, rules, widen_window, window_pairs

__all__ = ["default_conf", "exhaustive_pairs", "load_conf", "make_pairs", "revisits", "rules",
           "widen_window", "window_pairs"]
