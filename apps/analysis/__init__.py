"""``bodylink analyze``: the paper's metrics, statistics, figures and report, from recordings only."""
