"""Evaluation: the paper's Table I protocol (``cloudvision eval``) and the baselines it compares.

Modules (import the one you need; nothing heavy is imported here):

- ``queries``: query sets with ground truth (synthetic robot runs, the 7-Scenes split);
- ``results``: per-query records, the Table I summary, Markdown/JSON/CDF-plot writers;
- ``baselines``: retrieval only, SIFT + PnP-RANSAC, the SfM map, the engine ("ours");
- ``runner``: runs rows over a query set;
- ``cli``: the ``cloudvision eval`` command.
"""
