"""``bodylink campaign``: simulated participants who differ, each a whole session, then the analysis."""
