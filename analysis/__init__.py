"""The analysis of run trees: what ``plot.py`` and ``python -m analysis.summarize`` print.

One concern a module, from the data up:

* :mod:`analysis.runs`: loading ``{root}/{task}/{variant}/seed_{n}/`` (progress, result, config);
* :mod:`analysis.checks`: cells whose runs differ in settings; a campaign's groups not started;
* :mod:`analysis.curves`: seed-aggregated curves and final cells (Fig. 1/2, Table 2);
* :mod:`analysis.ablation`: Fig. 2's groups, the base cut to the ablations' horizon;
* :mod:`analysis.fmt`: number and horizon formats;
* :mod:`analysis.tables`: Table 2 and the ablation tables in Markdown, LaTeX, JSON;
* :mod:`analysis.aggregates`: rliable's IQM, mean and probability of improvement;
* :mod:`analysis.claims`, :mod:`analysis.claims_report`: the paper's claims, their rules,
  statistics and verdicts, and ``claims.md``;
* :mod:`analysis.figures`: Fig. 1 and Fig. 2;
* :mod:`analysis.report`: all of ``plot.py``'s outputs in one pass;
* :mod:`analysis.groups`, :mod:`analysis.readme`, :mod:`analysis.summarize`: a campaign's
  groups table, its cost and 10⁶ projection, and the README blocks;
* :mod:`analysis.collect`: copying a run tree's text files into ``results/``, with the
  bf16-against-fp32 check.

It imports ``harness`` (settings, machine descriptions), ``campaign.manifest`` and
``paper_results``; none of them imports it.
"""
