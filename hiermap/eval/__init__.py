"""Evaluation protocol of method.md §7: ground truth, matches at node and frame level, PR scores.

* `groundtruth` — travelled path, candidates (exclusion window), ground-truth revisits;
* `scoring` — PR curve, recall at 100 % precision, F1max, PR-AUC;
* `protocol` — TP/FP of a method's matches, node vs frame level, localization error;
* `ours` — our method's matches from recorded labels / beliefs / eigenframes;
* `suite` — our method and every peer on the same frames, one result dict;
* `plots` — PR curves, trajectory with loop closures, posterior over nodes (matplotlib, lazy).
"""
