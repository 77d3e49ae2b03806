"""Campaigns: Monte Carlo robustness studies, many flights from one TOML spec, on this machine
or a Ray cluster, every run replayable (``tiltquad fly --config DIR/runs/<id>.json``).

    from tiltquad.campaign import load_spec, run_campaign, summary
    campaign = load_spec("examples/robustness.toml")      # every run's RunConfig, checked
    run_campaign(campaign, "out/robustness", jobs=2)       # rows, results.parquet, summary.png
    print(summary(Path("out/robustness")))

`spec` reads and expands the spec, `runner` flies the runs (engines ``local`` and ``ray``) and
`results` makes the rows, the table and the summary. docs/campaigns.md has the vocabulary, the
output folder and how a study sizes on a cluster.
"""

from __future__ import annotations

from .runner import ENGINES, CampaignError, Outcome, execute, read_rows, run_campaign, summary
from .spec import KEYS, Campaign, SpecError, load_spec, parse_spec

__all__ = [
    "ENGINES", "KEYS", "Campaign", "CampaignError", "Outcome", "SpecError", "execute",
    "load_spec", "parse_spec", "read_rows", "run_campaign", "summary",
]
