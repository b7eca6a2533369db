"""The detector's named choices (parameter values), shared by the detector and its parameter table."""
from __future__ import annotations

POLARITIES = ("bright", "dark", "both")
MODES = ("fast", "exhaustive")
#: 'contrast': the contrast-invariant dual statistic (`atr_ros.core.contrast`); 'thesis': the
#: thesis' own normalised metrics z1 = C(X, T) / |T|, z2 = 1 - C(X-bar, T') / |T'| (eqs. 3.2-3.3)
STATISTICS = ("contrast", "thesis")
#: how the class competition ranks overlapping candidates: 'fit' by z1 alone (the template that
#: fits the object best wins, declared or not; the decision is made for the winner), 'score' and
#: 'raw' declared before undeclared, then by the normalised or the raw dual statistic
COMPETITION_RULES = ("fit", "score", "raw")
