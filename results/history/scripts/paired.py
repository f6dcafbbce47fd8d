"""Paired statistics shared by the results scripts (import it after putting
results/ on sys.path)."""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
from math import comb


def mcnemar(won, lost):
    """Exact two-sided McNemar p of `won` and `lost` discordant pairs."""
    n = won + lost
    return 1.0 if n == 0 else min(1.0, 2 * sum(comb(n, i) for i in range(min(won, lost) + 1)) / 2 ** n)
