"""Control analysis of one loop: integral metrics, margins and sensitivity peaks, FOPDT models, the fuzzy gain schedule."""
